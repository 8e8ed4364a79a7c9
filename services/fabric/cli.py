"""Command-line flags every process shares: Zenoh endpoints, mode and robot id."""

from __future__ import annotations

import logging
import os
import signal
import threading
from typing import Annotated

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
LogLevelOpt = Annotated[str, typer.Option("--log-level", help="debug, info, warning, error.")]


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
    interpreter's exit, waiting on Zenoh's callback thread."""
    hard = threading.Timer(deadline_s, os._exit, args=(0,))
    hard.daemon = True
    hard.start()


def raise_interrupt(signum: int, _frame=None) -> None:
    """A SIGTERM handler: stop the way Ctrl-C does, so `finally` blocks stop children and
    finish files. Once: a second SIGTERM during that clean-up is ignored rather than
    cutting it short (SIGKILL still ends the process)."""
    signal.signal(signum, signal.SIG_IGN)
    raise KeyboardInterrupt
