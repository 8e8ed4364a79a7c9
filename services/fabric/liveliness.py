"""Liveliness tokens `alive/{kind}/{id}` and a watcher of who is alive."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from schemas import keys

log = logging.getLogger(__name__)


def declare_alive(session: zenoh.Session, kind: str, ident: str) -> zenoh.LivelinessToken:
    """Announce this process; the token vanishes when the session closes or dies."""
    return session.liveliness().declare_token(keys.alive(kind, ident))


class LivelinessWatcher:
    """Tracks alive tokens under a key expression and reports appear/vanish events.

    `on_change(kind, ident, alive)` runs on Zenoh's thread; keep it short.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str = keys.ALIVE_ALL,
        on_change: Callable[[str, str, bool], None] | None = None,
    ):
        self._alive: set[tuple[str, str]] = set()
        self._cond = threading.Condition()
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(key_expr, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 3 or parts[0] != "alive":
            return
        who = (parts[1], parts[2])
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if alive:
                self._alive.add(who)
            else:
                self._alive.discard(who)
            self._cond.notify_all()
        log.info("%s/%s %s", who[0], who[1], "appeared" if alive else "vanished")
        if self._on_change is not None:
            try:
                self._on_change(who[0], who[1], alive)
            except Exception:
                log.exception("liveliness on_change failed")

    def alive(self, kind: str | None = None) -> set[tuple[str, str]]:
        with self._cond:
            return {w for w in self._alive if kind is None or w[0] == kind}

    def is_alive(self, kind: str, ident: str) -> bool:
        with self._cond:
            return (kind, ident) in self._alive

    def wait_for(self, kind: str, ident: str, alive: bool = True, timeout: float = 5.0) -> bool:
        """Block until (kind, ident) is alive (or gone, with alive=False); False on timeout."""
        end = time.monotonic() + timeout
        with self._cond:
            while ((kind, ident) in self._alive) != alive:
                remaining = end - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
            return True

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
