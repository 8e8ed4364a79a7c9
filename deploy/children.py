"""Child processes that never outlive the command that started them.

A command that starts a stack (deploy up/demo, recorder collect, trainer eval, trainer
train) stops its children in a `finally`; that cannot run when the command is killed
with SIGKILL or by the OOM killer. So each child also asks Linux to send it SIGTERM
when its parent dies (prctl PR_SET_PDEATHSIG, set between fork and exec), and each
child stops its own children on SIGTERM as usual; what is left in a child's own process
group after it exits is killed, so helpers it started itself go too.

Linux only (prctl); elsewhere children start as before. The signal follows the thread
that started the child: start children from a thread that lives as long as they should.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable

from services.fabric.cli import LIBC as _libc
from services.fabric.cli import PR_SET_PDEATHSIG


def _die_with(parent: int):
    def set_death_signal() -> None:  # runs in the child, after fork, before exec
        # no signal blocked: exec keeps the mask of the thread that forked, and a child
        # whose SIGTERM stays pending would never stop
        signal.pthread_sigmask(signal.SIG_SETMASK, set())
        _libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return set_death_signal


def popen(argv: list[str], own_group: bool = False, **kwargs) -> subprocess.Popen:
    """subprocess.Popen whose child gets SIGTERM when this process dies; `own_group`
    puts it in a session of its own (a Ctrl-C in the terminal reaches only us), whose
    stragglers stop() kills after the child itself is gone."""
    preexec = _die_with(os.getpid()) if _libc is not None else None
    proc = subprocess.Popen(argv, preexec_fn=preexec, start_new_session=own_group, **kwargs)
    proc.own_group = own_group  # type: ignore[attr-defined]
    return proc


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL what is left of the process group proc leads (no-op if it leads none)."""
    if getattr(proc, "own_group", False):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass  # nothing left


def stop(
    proc: subprocess.Popen, timeout_s: float = 15.0, on_event: Callable[[str], None] | None = None
) -> int:
    """SIGTERM (the child stops its own children, finishing files), SIGKILL after
    timeout_s, then SIGKILL to anything left in its group; the exit code. `on_event`
    hears what happened to a child that was still running."""
    say = on_event or (lambda _text: None)
    running = proc.poll() is None
    if running:
        proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        say("did not stop in time; killed")
        proc.kill()
        proc.wait()
    if running:
        say(f"stopped (code {proc.returncode})")
    kill_group(proc)
    return proc.returncode


def stop_all(procs: list[subprocess.Popen], timeout_s: float = 15.0) -> None:
    """Stop procs, last started first: SIGTERM to all, then wait for each."""
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in reversed(procs):
        stop(p, timeout_s)
