"""Open a Zenoh session from settings.

Embedded default (docs/ARCHITECTURE.md): a router on tcp/127.0.0.1:7447, every other
process a peer connecting to it, multicast scouting off, explicit loopback endpoints.
`ZENOH_CONFIG` (a JSON5 Zenoh config) replaces the defaults; `--connect` / `--listen`
flags override its endpoints.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import BaseModel, Field

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

_log_once = threading.Lock()
_log_ready = False


class ZenohSettings(BaseModel):
    """The Zenoh part of every process's settings."""

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] | None = Field(
        default=None, description="endpoints to connect to (default: the embedded router)"
    )
    listen: list[str] | None = Field(
        default=None, description="endpoints to listen on (peer default: tcp/127.0.0.1:0)"
    )
    config_file: Path | None = Field(
        default=None, description="JSON5 Zenoh config; defaults to $ZENOH_CONFIG"
    )
    multicast_scouting: bool = False
    connect_timeout_ms: int = 5000
    username: str | None = Field(
        default=None, description="user/password authentication at a secured router"
    )
    password: str | None = Field(default=None, repr=False)
    tls_root_ca: Path | None = Field(
        default=None, description="CA certificate that signed the router's TLS certificate"
    )


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    conf.insert_json5(key, json.dumps(value))


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """Build the zenoh.Config a process opens its session with."""
    path = settings.config_file or os.environ.get("ZENOH_CONFIG")
    if path:
        if not Path(path).is_file():
            raise FileNotFoundError(f"Zenoh config file not found: {path}")
        conf = zenoh.Config.from_file(str(path))
        if settings.connect is not None:
            _insert(conf, "connect/endpoints", settings.connect)
        if settings.listen is not None:
            _insert(conf, "listen/endpoints", settings.listen)
        _credentials(conf, settings)
        return conf

    conf = zenoh.Config()
    _insert(conf, "mode", settings.mode)
    _insert(conf, "scouting/multicast/enabled", settings.multicast_scouting)
    if settings.mode == "router":
        connect = settings.connect or []
        listen = settings.listen if settings.listen is not None else [DEFAULT_ROUTER]
    else:
        connect = settings.connect if settings.connect is not None else [DEFAULT_ROUTER]
        listen = settings.listen if settings.listen is not None else []
        if settings.mode == "peer" and settings.listen is None:
            listen = ["tcp/127.0.0.1:0"]
    _insert(conf, "connect/endpoints", connect)
    _insert(conf, "listen/endpoints", listen)
    # Start even when the router is not up yet, and keep retrying in the background:
    # a robot process must not die because the router restarts.
    _insert(conf, "connect/timeout_ms", settings.connect_timeout_ms)
    _insert(conf, "connect/exit_on_failure", False)
    _insert(
        conf,
        "connect/retry",
        {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
    )
    _credentials(conf, settings)
    return conf


def _credentials(conf: zenoh.Config, settings: ZenohSettings) -> None:
    """User/password and the TLS root CA for a secured router (deploy/zenoh/router.json5)."""
    if settings.tls_root_ca is not None:
        _insert(conf, "transport/link/tls/root_ca_certificate", str(settings.tls_root_ca))
    if settings.username is not None:
        _insert(conf, "transport/auth/usrpwd/user", settings.username)
        _insert(conf, "transport/auth/usrpwd/password", settings.password or "")


def open_session(settings: ZenohSettings | None = None) -> zenoh.Session:
    """Open a session; the caller must close() it (exit without close can hang)."""
    global _log_ready
    with _log_once:
        if not _log_ready:
            zenoh.init_log_from_env_or("error")
            _log_ready = True
    return zenoh.open(zenoh_config(settings or ZenohSettings()))
