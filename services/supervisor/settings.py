"""Settings of the supervisor."""

from __future__ import annotations

from pathlib import Path

from pydantic import AliasChoices, Field
from pydantic_settings import SettingsConfigDict

from services.fabric.settings import ProcessSettings


class SupervisorSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_SUPERVISOR_", env_nested_delimiter="__")

    host: str = "127.0.0.1"
    port: int = 8000
    api_token: str | None = Field(
        None,
        validation_alias=AliasChoices("PNR_API_TOKEN", "api_token"),
        description="bearer token for mutating calls (generated and printed when unset)",
    )
    api_read_token: str | None = Field(
        None,
        validation_alias=AliasChoices("PNR_API_READ_TOKEN", "api_read_token"),
        description="read-only bearer token (dashboards): GETs, events, metrics, docs",
    )
    max_body_bytes: int = Field(64 * 1024, gt=0, description="larger request bodies get 413")
    max_event_streams: int = Field(32, gt=0, description="concurrent SSE clients")
    db_path: Path = Path("data/supervisor.sqlite")
    checkpoint: str | None = Field(None, description="default FTACT checkpoint for recoveries")
    policy_wait_s: float = Field(10.0, gt=0, description="wait for a policy server to be alive")
    handover_timeout_s: float = Field(120.0, gt=0, description="operator must accept/finish")
    handover_repeat_s: float = Field(2.0, gt=0, description="repeat the request until accepted")
    start_timeout_s: float = Field(60.0, gt=0, description="policy start (checkpoint load)")
