"""A command that starts a stack leaves nothing running when it is SIGKILLed (issue 19):
its `finally` never runs, so each child must notice its parent's death by itself."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from tests.conftest import ROOT, free_port


def _command(what: str, tmp_path, ckpt) -> tuple[list[str], list[str]]:
    """argv, and the module names that must be running before the kill."""
    port, zport = str(free_port()), str(free_port())
    py = [sys.executable, "-m"]
    if what == "deploy up":
        argv = [*py, "deploy", "up", "--clock", "lockstep", "--no-cameras", "--port", port,
                "--router-port", zport, "--data", str(tmp_path),
                "--checkpoint", str(ckpt)]  # fmt: skip
        return argv, ["sim_robot", "services.supervisor", "services.policy_server"]
    if what == "deploy demo":
        argv = [*py, "deploy", "demo", "--out", str(tmp_path), "--checkpoint", str(ckpt),
                "--port", port, "--router-port", zport]  # fmt: skip
        return argv, ["sim_robot", "services.supervisor", "services.teleop"]
    if what == "recorder collect":
        argv = [*py, "recorder", "collect", "--episodes", "5", "--out", str(tmp_path)]
        return argv, ["sim_robot", "services.teleop", "recorder"]
    argv = [*py, "trainer", "eval", "--checkpoint", str(ckpt), "--trials", "20",
            "--out", str(tmp_path / "e.json"), "--workers", "1"]  # fmt: skip
    return argv, ["sim_robot", "services.policy_server"]


def _cmdline(p: psutil.Process) -> str:
    try:
        return " ".join(p.cmdline())
    except psutil.Error:
        return ""  # gone meanwhile


def _status(p: psutil.Process) -> str:
    try:
        return p.status()
    except psutil.Error:
        return "gone"


@pytest.mark.parametrize(
    "what",
    ["deploy up", "deploy demo", "recorder collect", "trainer eval"],
)
def test_sigkill_leaves_no_child_behind(what, tmp_path, checkpoint):
    argv, wanted = _command(what, tmp_path, checkpoint)
    env = {**os.environ, "PNR_API_TOKEN": "t"}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    tree: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 240
        while True:
            assert proc.poll() is None, f"{what} exited with {proc.returncode} before the kill"
            tree = psutil.Process(proc.pid).children(recursive=True)
            lines = [_cmdline(p) for p in tree]
            if all(any(f"-m {m} " in ln or ln.endswith(f"-m {m}") for ln in lines) for m in wanted):
                break
            assert time.monotonic() < deadline, f"{what} never started {wanted}: {lines}"
            time.sleep(0.5)
        time.sleep(3.0)  # its children have started their own (render workers)
        tree = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        # each child stops within its hard exit (the recorder's is 20 s after the SIGTERM,
        # which closing its files may need on a loaded machine): only a hung one stays
        _, alive = psutil.wait_procs(tree, timeout=60)
        alive = [p for p in alive if _status(p) not in ("zombie", "gone")]  # exited: init reaps
        assert not alive, [f"{_status(p)} {_cmdline(p)}" for p in alive]
    finally:
        for p in tree:  # never leave them to the next test
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        if proc.poll() is None:
            proc.kill()


HELPER = """
import multiprocessing as mp, os, time
from services.fabric.cli import die_outright_with

def helper(parent):
    die_outright_with(parent)
    time.sleep(600)

if __name__ == "__main__":
    p = mp.get_context("fork").Process(target=helper, args=(os.getpid(),))
    p.start()
    print(p.pid, flush=True)
    time.sleep(600)
"""


def test_a_worker_that_dies_with_its_parent_goes_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(HELPER)
    parent = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.PIPE,
                              env={**os.environ, "PYTHONPATH": str(ROOT)}, text=True)  # fmt: skip
    try:
        helper = psutil.Process(int(parent.stdout.readline()))
        time.sleep(0.5)
        assert helper.is_running() and _status(helper) != "zombie"
        parent.kill()
        parent.wait(10)
        gone, _ = psutil.wait_procs([helper], timeout=10)
        assert gone or _status(helper) in ("zombie", "gone"), "the helper outlived its parent"
    finally:
        parent.kill()
        try:
            helper.kill()
        except (psutil.Error, NameError):
            pass


def test_a_worker_whose_parent_is_already_gone_exits_at_once():
    proc = subprocess.run(
        [sys.executable, "-c", "from services.fabric.cli import die_outright_with\n"
         "die_outright_with(1)\nprint('still here')"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0 and "still here" not in proc.stdout


def test_an_eval_that_fails_after_its_stack_started_stops_it(tmp_path, checkpoint):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(checkpoint, broken)
    (broken / "model.safetensors").write_bytes(b"not a model")  # the server cannot load it
    argv = [sys.executable, "-m", "trainer", "eval", "--checkpoint", str(broken), "--trials",
            "2", "--out", str(tmp_path / "e.json")]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip
    seen: dict[int, psutil.Process] = {}
    lines: dict[int, str] = {}
    while proc.poll() is None:  # every process the eval started while it ran
        try:
            for p in psutil.Process(proc.pid).children(recursive=True):
                seen.setdefault(p.pid, p)
        except psutil.NoSuchProcess:
            break
        for pid, p in seen.items():  # read again each time: one caught before its exec has none yet
            lines[pid] = _cmdline(p) or lines.get(pid, "")
        time.sleep(0.2)
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode != 0 and "refused" in out, out[-2000:]
    started = " | ".join(lines.values())
    assert "sim_robot" in started and "services.policy_server" in started, started
    _, alive = psutil.wait_procs(list(seen.values()), timeout=30)
    assert not alive, [_cmdline(p) for p in alive]


PEEK = (
    "import ctypes, signal; from services.fabric.cli import PR_GET_PDEATHSIG, "
    "die_outright_with_parent; die_outright_with_parent(); v = ctypes.c_int(0); "
    "ctypes.CDLL(None).prctl(PR_GET_PDEATHSIG, ctypes.byref(v), 0, 0, 0); print(v.value)"
)


def test_a_child_with_nothing_to_save_dies_outright_with_its_parent():
    """The router turns the SIGTERM it was started with into SIGKILL; run by hand it keeps
    no death signal at all (closing the terminal must not kill a router someone started)."""
    from deploy import children

    proc = children.popen([sys.executable, "-c", PEEK], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.communicate(timeout=60)[0].strip() == str(int(signal.SIGKILL))
    by_hand = subprocess.run([sys.executable, "-c", PEEK], cwd=ROOT, capture_output=True, text=True)
    assert by_hand.stdout.strip() == "0", by_hand.stderr
