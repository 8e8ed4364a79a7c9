"""Supervised child processes: start in order, restart a crash with backoff, stop cleanly.

Children run in their own process group, so a Ctrl-C reaches only the launcher,
which then stops them in reverse start order with SIGTERM (each closes its session
and finishes its files) and SIGKILLs whatever is still alive after a grace period,
left-overs in each child's group included. A child also gets SIGTERM if the launcher
dies without stopping it (SIGKILL included): deploy/children.py.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from deploy import children
from deploy.stack import Service

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RestartPolicy:
    """Exponential backoff: first_s, doubling up to max_s; reset after stable_s of uptime."""

    first_s: float = 1.0
    max_s: float = 30.0
    stable_s: float = 60.0

    def delay(self, failures: int) -> float:
        return min(self.max_s, self.first_s * 2 ** max(0, failures - 1))


@dataclass
class Child:
    service: Service
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    started: float = 0.0
    ready: threading.Event = field(default_factory=threading.Event)
    restarts: int = 0
    failures: int = 0  # consecutive crashes, for the backoff
    restart_at: float | None = None
    exited: bool = False  # stayed down (a launcher that does not restart)


class Launcher:
    """Runs services as children of this process; `on_event(name, text)` sees lifecycle news."""

    def __init__(
        self,
        services: list[Service],
        log_dir: Path,
        env: dict[str, str] | None = None,
        policy: RestartPolicy | None = None,
        on_event: Callable[[str, str], None] | None = None,
        stop_timeout_s: float = 15.0,
        restart: bool = True,
    ):
        """`restart` False: a child that exits stays down (reported once, see exited())."""
        self.log_dir = log_dir
        self.restart = restart
        self.policy = policy or RestartPolicy()
        self.on_event = on_event or (lambda name, text: log.info("%s: %s", name, text))
        self.stop_timeout_s = stop_timeout_s
        base = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.children = [Child(svc, {**base, **svc.env}) for svc in services]
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._monitor = threading.Thread(target=self._watch, name="launcher", daemon=True)

    # ------------------------------------------------------------------ start
    def start(self, ready_timeout_s: float = 180.0, wait: bool = True) -> None:
        """Start every child (they come up in parallel); optionally wait until all are ready."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for child in self.children:
            self._spawn(child)
        self._monitor.start()
        if wait:
            self.wait_ready(ready_timeout_s)

    def wait_ready(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        for child in self.children:
            if not child.ready.wait(max(0.0, end - time.monotonic())):
                name = child.service.name
                raise TimeoutError(
                    f"{name} not ready in {timeout_s:.0f} s; see {self.log_path(child)}"
                )

    def log_path(self, child: Child) -> Path:
        return self.log_dir / f"{child.service.name.replace(':', '-')}.log"

    def exited(self) -> list[str]:
        """The children that are down for good (only when not restarting)."""
        return [c.service.name for c in self.children if c.exited]

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.service.name == name)

    def _spawn(self, child: Child) -> None:
        child.ready.clear()
        logf = open(self.log_path(child), "a")  # noqa: SIM115 - closed by the reader thread
        logf.write(f"---- start {time.strftime('%Y-%m-%d %H:%M:%S')} restart {child.restarts}\n")
        logf.flush()
        child.proc = children.popen(
            [sys.executable, *child.service.argv],
            own_group=True,  # Ctrl-C reaches the launcher only; stop() signals the group
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=child.env,
            text=True,
        )
        child.started = time.monotonic()
        child.restart_at = None
        threading.Thread(target=self._read, args=(child, child.proc, logf), daemon=True).start()
        self.on_event(child.service.name, f"started (pid {child.proc.pid})")

    def _read(self, child: Child, proc: subprocess.Popen, logf) -> None:
        """Copy the child's output to its log; note the ready line."""
        with logf:
            for line in proc.stdout:  # type: ignore[union-attr]
                logf.write(line)
                logf.flush()
                if not child.ready.is_set() and child.service.ready in line:
                    child.ready.set()
                    took = time.monotonic() - child.started
                    self.on_event(child.service.name, f"ready in {took:.1f} s")

    # ------------------------------------------------------------------ supervise
    def _watch(self) -> None:
        while not self._stopping.wait(0.2):
            now = time.monotonic()
            with self._lock:
                for child in self.children:
                    self._check(child, now)

    def _check(self, child: Child, now: float) -> None:
        proc = child.proc
        if child.restart_at is not None:
            if now >= child.restart_at and not self._stopping.is_set():
                child.restarts += 1
                self._spawn(child)
            return
        if proc is None or proc.poll() is None or child.exited:
            return
        uptime = now - child.started
        if not self.restart:
            child.exited = True
            child.ready.clear()
            self.on_event(child.service.name, f"exited with code {proc.returncode}")
            return
        child.failures = 1 if uptime >= self.policy.stable_s else child.failures + 1
        delay = self.policy.delay(child.failures)
        child.restart_at = now + delay
        child.ready.clear()
        self.on_event(
            child.service.name,
            f"exited with code {proc.returncode} after {uptime:.1f} s; restart in {delay:.1f} s",
        )

    # ------------------------------------------------------------------ stop
    def stop(self) -> dict[str, int | None]:
        """SIGTERM in reverse start order, SIGKILL after the grace period; exit codes."""
        self._stopping.set()
        if self._monitor.is_alive():
            self._monitor.join(timeout=2)
        codes: dict[str, int | None] = {}
        with self._lock:
            for child in reversed(self.children):
                codes[child.service.name] = self._stop_child(child)
        return codes

    def _stop_child(self, child: Child) -> int | None:
        if child.proc is None:
            return None
        name = child.service.name
        return children.stop(child.proc, self.stop_timeout_s, lambda x: self.on_event(name, x))

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
