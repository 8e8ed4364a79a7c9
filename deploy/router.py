"""The embedded Zenoh router: a Python session in router mode (no zenohd on PyPI)."""

from __future__ import annotations

import logging
import signal
import threading

from services.fabric import ZenohSettings, declare_alive, open_session
from services.fabric.cli import die_outright_with_parent, exit_within

log = logging.getLogger(__name__)


def run_router(zenoh: ZenohSettings, router_id: str = "router") -> None:
    """Serve until SIGINT/SIGTERM, announcing alive/router/{router_id}."""
    die_outright_with_parent()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    settings = zenoh.model_copy(update={"mode": "router"})
    session = open_session(settings)
    token = declare_alive(session, "router", router_id)
    log.info("router %s up, listening on %s", router_id, settings.listen or ["tcp/127.0.0.1:7447"])
    print(f"router {router_id} ready", flush=True)
    try:
        stop.wait()
    finally:
        # nothing to save here: a close that hangs (its clients going at the same moment,
        # as when the command that started the stack is killed) must not keep the port
        exit_within(5.0)
        token.undeclare()
        session.close()
        log.info("router %s stopped", router_id)
