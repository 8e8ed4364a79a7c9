"""The local launcher and `deploy up`: supervised children, restart with backoff, Ctrl-C.

`deploy demo` (the README's main job) runs here too, from a machine with no
checkpoint: it makes a tiny one, triggers a recovery over REST and prints a summary.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import httpx
import pytest

from deploy.launcher import Launcher, RestartPolicy
from deploy.stack import Service, embedded_stack
from tests.conftest import ROOT, free_port


def test_backoff_doubles_up_to_the_cap():
    p = RestartPolicy(first_s=1.0, max_s=30.0)
    assert [p.delay(n) for n in range(1, 8)] == [1, 2, 4, 8, 16, 30, 30]


def test_launcher_restarts_a_crashing_child_with_growing_delays(tmp_path):
    events: list[tuple[float, str, str]] = []
    lock = threading.Lock()

    def note(name, text):
        with lock:
            events.append((time.monotonic(), name, text))

    svc = Service("crasher", "tests.crash_child")
    launcher = Launcher(
        [svc], tmp_path, policy=RestartPolicy(first_s=0.3, max_s=1.2, stable_s=60), on_event=note
    )
    launcher.start(ready_timeout_s=30)
    end = time.monotonic() + 30
    while time.monotonic() < end:
        with lock:
            starts = [t for t, _, text in events if text.startswith("started")]
        if len(starts) >= 5:
            break
        time.sleep(0.1)
    codes = launcher.stop()
    exits = [(t, text) for t, _, text in events if text.startswith("exited")]
    assert len(starts) >= 5, events
    assert all("code 3" in e for _, e in exits), exits
    delays = [float(re.search(r"restart in ([0-9.]+) s", e).group(1)) for _, e in exits[:4]]
    assert delays == [0.3, 0.6, 1.2, 1.2], delays  # doubling, capped at max_s
    for (t_exit, _), t_start, delay in zip(exits[:4], starts[1:5], delays, strict=True):
        assert t_start - t_exit >= delay - 0.05, (t_start - t_exit, delay)  # it waited
    assert "crasher" in codes
    assert "restart 4" in (tmp_path / "crasher.log").read_text()  # one log, appended


def test_a_launcher_that_does_not_restart_reports_the_exit_once(tmp_path):
    """What collect and eval run their stacks with: a crash is an error, not a restart."""
    events: list[str] = []
    launcher = Launcher([Service("crasher", "tests.crash_child")], tmp_path,
                        on_event=lambda _n, text: events.append(text), restart=False)  # fmt: skip
    launcher.start(ready_timeout_s=30)
    end = time.monotonic() + 10
    while not launcher.exited() and time.monotonic() < end:
        time.sleep(0.1)
    time.sleep(1.0)  # a restart would have come by now
    launcher.stop()
    assert launcher.exited() == ["crasher"]
    assert [e for e in events if e.startswith(("started", "exited"))] == [
        events[0], "exited with code 3"
    ], events  # fmt: skip
    assert events[0].startswith("started")


def test_stack_lists_every_process_once_per_robot():
    names = [s.name for s in embedded_stack(robots=2)]
    assert names.count("policy_server") == 1 and names.count("supervisor") == 1
    assert names.count("console") == 1
    for rid in ("ghost-01", "ghost-02"):
        for kind in ("sim_robot", "recorder", "teleop"):
            assert f"{kind}:{rid}" in names


def _read_until(proc, pattern: str, timeout: float, seen: list[str]) -> re.Match:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                raise AssertionError(f"exited {proc.returncode}: {''.join(seen[-30:])}")
            continue
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no '{pattern}' in {timeout} s: {''.join(seen[-30:])}")


def test_deploy_up_restarts_a_killed_robot_and_stops_on_ctrl_c(tmp_path):
    port, zport = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy", "up", "--clock", "lockstep", "--no-cameras",
         "--port", str(port), "--router-port", str(zport), "--data", str(tmp_path)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "COLUMNS": "200", "PNR_API_TOKEN": "t"},
    )  # fmt: skip
    seen: list[str] = []
    try:
        m = _read_until(proc, r"sim_robot:ghost-01: started \(pid (\d+)\)", 180, seen)
        sim_pid = int(m.group(1))
        _read_until(proc, "stack up", 180, seen)
        base = f"http://127.0.0.1:{port}"
        auth = {"Authorization": "Bearer t"}
        robots = httpx.get(f"{base}/v1/robots", timeout=30, headers=auth).json()  # a slow CI box
        assert any(r["robot_id"] == "ghost-01" for r in robots), robots

        os.kill(sim_pid, signal.SIGKILL)
        _read_until(proc, r"sim_robot:ghost-01: exited with code -9", 10, seen)
        _read_until(proc, r"sim_robot:ghost-01: ready", 120, seen)
        end = time.monotonic() + 20
        while time.monotonic() < end:
            robots = httpx.get(f"{base}/v1/robots", timeout=5, headers=auth).json()
            if any(r["robot_id"] == "ghost-01" and r["alive"] for r in robots):
                break
            time.sleep(0.3)
        else:
            raise AssertionError(f"restarted robot not alive: {robots}")
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
        rest = proc.stdout.read()
        assert rc == 0, rest
        assert "stopped cleanly" in rest, rest
        for name in ("supervisor", "policy_server", "recorder:ghost-01", "router"):
            assert f"{name}: stopped" in rest or f"{name}: stopped" in "".join(seen), rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.timeout(600)  # 150-290 s on CI's two workers: the default 300 s is for hangs
@pytest.mark.slow
def test_demo_from_nothing_makes_a_checkpoint_and_recovers(tmp_path):
    """The README's main job, on a machine without a trained or shipped checkpoint."""
    out, runs = tmp_path / "demo", tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy", "demo", "--out", str(out), "--runs", str(runs),
         "--shipped", str(tmp_path / "models" / "ftact"),
         "--port", str(free_port()), "--router-port", str(free_port())],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-4000:]
    assert "no trained FTACT checkpoint" in text
    assert "POST /v1/recoveries -> 202" in text
    for kind in ("created", "stage_started", "escalated", "finished"):
        assert kind in text, text[-3000:]
    assert "resolved_by_operator" in text and "bottle standing" in text, text[-3000:]
    assert list((out / "episodes").glob("*recovery-*.mcap"))
    assert list(out.glob("*-ft.png"))
    assert (runs / "demo-tiny" / "pnr_train.json").is_file()


def test_the_stack_env_prefixes_are_the_settings_models_own():
    """deploy/stack.py points each child at the router by its settings' env prefix; one
    fact, so the copy there is checked against each process's settings model."""
    from deploy.stack import ENV_PREFIX
    from recorder.settings import RecorderSettings
    from services.console.settings import ConsoleSettings
    from services.policy_server.settings import PolicyServerSettings
    from services.supervisor.settings import SupervisorSettings
    from services.teleop.settings import TeleopSettings
    from sim_robot.settings import SimRobotSettings

    models = {
        "sim_robot": SimRobotSettings,
        "services.teleop": TeleopSettings,
        "recorder": RecorderSettings,
        "services.policy_server": PolicyServerSettings,
        "services.supervisor": SupervisorSettings,
        "services.console": ConsoleSettings,
    }
    assert ENV_PREFIX == {mod: m.model_config["env_prefix"] for mod, m in models.items()}
