"""Container health: is a process's liveliness token visible at the router?"""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from deploy.stack import ENV_PREFIX
from schemas import keys
from services.fabric import LivelinessWatcher, open_session
from services.fabric.settings import ProcessSettings


def settings_for(module: str) -> ProcessSettings:
    """A module's Zenoh settings from its own environment prefix (PNR_SIM_..., ...)."""
    prefix = ENV_PREFIX.get(module, "PNR_DEPLOY_")
    cls = type(
        "HealthSettings",
        (ProcessSettings,),
        {"model_config": SettingsConfigDict(env_prefix=prefix, env_nested_delimiter="__")},
    )
    return cls()


def is_alive(kind: str, ident: str, module: str = "deploy", timeout: float = 5.0) -> bool:
    z = open_session(settings_for(module).zenoh)
    try:
        # just this token: an identity may watch only its own (deploy/acl.py)
        watcher = LivelinessWatcher(z, keys.alive(kind, ident))
        try:
            return watcher.wait_for(kind, ident, timeout=timeout)
        finally:
            watcher.close()
    finally:
        z.close()
