"""Settings of the launcher and the router."""

from __future__ import annotations

from pydantic_settings import SettingsConfigDict

from services.fabric.settings import ProcessSettings


class DeploySettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_DEPLOY_", env_nested_delimiter="__")

    port: int = 8000  # the supervisor's REST port, passed on by `deploy up --port`
    router_id: str = "router"
