"""Shared fixtures: a real Zenoh router process on a free loopback port."""

from __future__ import annotations

import inspect
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from deploy.stack import free_port  # noqa: F401  (tests and benchmarks import it from here)

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# policy servers that tests start load checkpoints that tests make in temporary folders
os.environ.setdefault(
    "PNR_POLICY_CHECKPOINT_ROOTS",
    json.dumps([tempfile.gettempdir(), str(ROOT / "runs"), str(ROOT / "models")]),
)


# What makes a test end-to-end: it starts processes (a router, a service, a trainer),
# itself, through a fixture, or through a helper of its module. `./pnr test -m "not e2e"`
# is the inner loop; CI runs everything.
E2E_FIXTURES = {"router", "session", "checkpoint"}
E2E_CALLS = ("spawn(", "subprocess.", "Launcher(", "collect(", "evaluate(")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = [d for ds in (info.name2fixturedefs.values() if info else ()) for d in ds]
        fns = [getattr(item, "function", None), *(d.func for d in defs)]
        module = getattr(item, "module", None)
        if E2E_FIXTURES & set(getattr(item, "fixturenames", ())) or any(
            c in _source_with_helpers(fn, module) for fn in fns for c in E2E_CALLS
        ):
            item.add_marker(pytest.mark.e2e)


# `PNR_TEST_CPU_LOG=FILE`: each test's CPU seconds (the worker and every process below
# it, reaped or alive) appended to FILE as JSON lines; benchmarks/bench_suite.py reads it.
CPU_LOG = os.environ.get("PNR_TEST_CPU_LOG")


def _cpu_below_here() -> float:
    """CPU seconds of this process, the children it reaped and those still alive."""
    import psutil

    me = psutil.Process()
    total = sum(me.cpu_times()[:4])
    for proc in me.children(recursive=True):
        try:
            total += sum(proc.cpu_times()[:4])
        except psutil.Error:
            pass  # gone: its parent's children times hold it once reaped
    return total


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if not CPU_LOG:
        yield
        return
    cpu, wall = _cpu_below_here(), time.monotonic()
    yield
    row = {"test": item.nodeid, "cpu_s": _cpu_below_here() - cpu, "wall_s": time.monotonic() - wall}
    with open(CPU_LOG, "a") as log:  # one short append per test: whole lines across workers
        log.write(json.dumps(row) + "\n")


def _source_with_helpers(fn, module, seen: set | None = None) -> str:
    """fn's source and that of the functions of its module it calls, transitively."""
    seen = set() if seen is None else seen
    if fn is None or fn in seen:
        return ""
    seen.add(fn)
    try:
        src = inspect.getsource(fn)
    except (OSError, TypeError):
        return ""
    for name, helper in vars(module).items() if module is not None else ():
        if inspect.isfunction(helper) and f"{name}(" in src:
            src += _source_with_helpers(helper, module, seen)
    return src


def output_after_stop(proc: subprocess.Popen[str]) -> str:
    """A subprocess's output for a failure message. Stopped first: reading the pipe of a
    live process blocks until it exits, which would turn the failure into a hang."""
    stop(proc, timeout=60)
    return proc.stdout.read() if proc.stdout else ""


def spawn(*args: str, ready: str | None = None, timeout: float = 30.0) -> subprocess.Popen[str]:
    """Start `python ARGS` from the repo root; wait for a line containing `ready`."""
    proc = subprocess.Popen(
        [sys.executable, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=None,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    if ready is not None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            if not line and proc.poll() is not None:
                raise RuntimeError(f"{args} exited with {proc.returncode} before '{ready}'")
            if ready in line:
                break
        else:
            proc.kill()
            raise TimeoutError(f"{args} not ready in {timeout} s")
    return proc


def owner_within(status, want: str | None, timeout: float = 5.0) -> str | None:
    """The robot's control owner, from a `latest` subscriber to its status, once it is
    `want` (or whatever it is at the timeout)."""
    end, owner = time.monotonic() + timeout, "unknown"
    while time.monotonic() < end:
        st = status.drain()
        owner = st.owner if st is not None else "unknown"
        if owner == want:
            break
        time.sleep(0.1)
    return owner


def queued(sub) -> list:
    """What a queue subscriber holds now. Never waits for a stream to go quiet: a robot's
    streams (joints, truth, a holding teleop bridge) do not."""
    out = []
    while (got := sub.recv(timeout=0)) is not None:
        out.append(got[0])
    return out


def stop(proc: subprocess.Popen[str], timeout: float = 10.0) -> int | None:
    from deploy import children

    return children.stop(proc, timeout)  # SIGTERM, SIGKILL after timeout


def router_process() -> Iterator[str]:
    """A real `python -m deploy router` on a free port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")
    yield endpoint
    stop(proc)


@pytest.fixture
def router() -> Iterator[str]:
    yield from router_process()


@pytest.fixture
def session(router):
    from services.fabric import ZenohSettings, open_session

    s = open_session(ZenohSettings(connect=[router]))
    yield s
    s.close()


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, worker_id) -> Path:
    """A tiny FTACT checkpoint trained by lerobot-train on two synthetic episodes, built
    once per test run, by the first test worker that needs it (the others wait on a lock
    for it; tests copy it before they change anything in it; its dataset is
    `checkpoint.parents[3] / "ds"`)."""
    import fcntl

    from recorder.convert import ConvertOptions, convert
    from tests import synthetic_episode as syn
    from tests.test_trainer import _train

    base = tmp_path_factory.getbasetemp()
    root = (base if worker_id == "master" else base.parent) / "policy"  # the run's, shared
    with open(f"{root}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        ckpt = root / "run" / "checkpoints" / "last" / "pretrained_model"
        if not (root / ".done").is_file():
            shutil.rmtree(root, ignore_errors=True)  # a worker that failed half-way
            root.mkdir()
            srcs = [syn.write_episode(root / f"ep{i}.mcap", 2.0, seed=i) for i in range(2)]
            convert(srcs, ConvertOptions(out=root / "ds", image_size=(32, 32), progress=False))
            proc = _train(
                "--dataset", str(root / "ds"), "--variant", "ftact", "--preset", "tiny",
                "--out", str(root / "run"),
            )  # fmt: skip
            assert proc.returncode == 0, proc.stderr[-2000:]
            (root / ".done").touch()
    return ckpt
