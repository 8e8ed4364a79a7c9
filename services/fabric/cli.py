"""What every process's command line shares: the Zenoh, robot-id, settings-file and log
flags, logging, and running until SIGINT/SIGTERM."""

from __future__ import annotations

import ctypes
import logging
import math
import os
import signal
import sys
import threading
from typing import Annotated, Protocol

import typer

ConnectOpt = Annotated[
    list[str] | None,
    typer.Option("--connect", "-e", help="Zenoh endpoint to connect to (repeatable)."),
]
ListenOpt = Annotated[
    list[str] | None,
    typer.Option("--listen", "-l", help="Zenoh endpoint to listen on (repeatable)."),
]
ModeOpt = Annotated[
    str | None, typer.Option("--mode", help="Zenoh mode: peer (default), client or router.")
]
RobotIdOpt = Annotated[str | None, typer.Option("--robot-id", help="Robot id (default ghost-01).")]
ConfigOpt = Annotated[
    str | None, typer.Option("--config", help="Settings file (TOML or JSON) for this process.")
]
PR_SET_PDEATHSIG = 1  # linux/prctl.h
PR_GET_PDEATHSIG = 2
LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None  # prctl

LogLevelOpt = Annotated[
    str | None, typer.Option("--log-level", help="debug, info, warning, error (default info).")
]


def zenoh_overrides(
    connect: list[str] | None, listen: list[str] | None, mode: str | None
) -> dict[str, object]:
    """Flags that were given, as a nested settings override (flags beat env and files)."""
    out: dict[str, object] = {}
    if connect:
        out["connect"] = connect
    if listen:
        out["listen"] = listen
    if mode:
        out["mode"] = mode
    return {"zenoh": out} if out else {}


def setup_logging(level: str = "info") -> None:
    """Structured-enough logs: time, level, logger, message on stderr."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
    )


def exit_within(deadline_s: float = 5.0) -> None:
    """End the process `deadline_s` from now, whatever still runs. For a command's last
    clean-up, once its files are finished: a Zenoh close can hang when the router goes at
    the same moment (the command that started the stack was killed), and so can the
    interpreter's exit, waiting on Zenoh's callback thread. A close that blocks in native
    code holding the GIL (zenoh-python #434, #188) keeps the timer thread from running,
    so SIGALRM, whose default action needs no interpreter, ends it 2 s later."""
    hard = threading.Timer(deadline_s, os._exit, args=(0,))
    hard.daemon = True
    hard.start()
    if threading.current_thread() is threading.main_thread():  # signal.signal's rule
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(math.ceil(deadline_s) + 2)


def die_outright_with(parent: int) -> None:
    """For a helper with nothing to save that a process started itself (a multiprocessing
    worker, not deploy.children.popen): SIGKILL when `parent` (its pid) dies, and exit now
    if it is already gone. Such a helper otherwise notices its parent only through a pipe
    it has not yet read, so one killed during start-up (a Zenoh session opening to a
    router that died with it) would stay. Linux only (prctl); elsewhere a no-op."""
    if LIBC is None:
        return
    LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the prctl took effect
        os._exit(0)


def die_outright_with_parent() -> None:
    """For a child with nothing to save (the embedded router, the teleop bridge): if it
    was started to die with its parent (deploy.children.popen), make that death SIGKILL.
    A SIGTERM handler needs the interpreter, which native code holding the GIL can keep
    from running (a Zenoh close or query while every client goes at once, zenoh-python
    #434): CI saw a teleop bridge stay 60 s after `recorder collect` was SIGKILLed
    (2026-12-24). SIGKILL needs nothing. A process started by hand (no death signal,
    docker-compose) is left as it is. Linux only (prctl); elsewhere a no-op."""
    if LIBC is None:
        return
    current = ctypes.c_int(0)
    if LIBC.prctl(PR_GET_PDEATHSIG, ctypes.byref(current), 0, 0, 0) == 0 and current.value:
        LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def raise_interrupt(signum: int, _frame=None) -> None:
    """A SIGTERM handler: stop the way Ctrl-C does, so `finally` blocks stop children and
    finish files. Once: a second SIGTERM during that clean-up is ignored rather than
    cutting it short (SIGKILL still ends the process)."""
    signal.signal(signum, signal.SIG_IGN)
    raise KeyboardInterrupt


def stop_on_sigterm() -> None:
    """SIGTERM raises KeyboardInterrupt once (raise_interrupt), and is unblocked: a
    blocked signal survives exec, so a process started from a thread that blocked it
    would never see its SIGTERM (pending, as CI's trainer did on 2026-12-21)."""
    signal.signal(signal.SIGTERM, raise_interrupt)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})


class Stoppable(Protocol):
    stop_event: threading.Event  # set to stop

    def close(self) -> None: ...


class Process(Stoppable, Protocol):
    """A long-running service: run() returns once stop_event is set; close() frees it."""

    def run(self) -> None: ...


def serve(main: Process, *helpers: Stoppable) -> None:
    """Run `main` until SIGINT/SIGTERM, which stops it and its helpers (threads beside it);
    then close the helpers and `main`, within 10 s: a Zenoh close can hang when the router
    went first."""

    def stop(*_) -> None:
        for p in (main, *helpers):
            p.stop_event.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        main.run()
    finally:
        exit_within(10.0)
        for p in (*helpers, main):
            p.close()
