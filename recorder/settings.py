"""Settings of the recorder."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.fabric.settings import ProcessSettings


class RecorderSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_REC_", env_nested_delimiter="__")

    out: Path = Path("data/episodes")
    duration_s: float | None = Field(None, description="record one episode of this length")
    chunk_size: int = Field(256 * 1024, ge=4096, description="MCAP chunk size in bytes")
    flush_s: float = Field(0.5, gt=0, description="flush to disk at least this often")
    queue_max: int = Field(20_000, ge=100, description="messages buffered before dropping")
    queue_max_bytes: int = Field(
        256 * 1024 * 1024, ge=1024 * 1024, description="bytes buffered before dropping"
    )
    preroll: bool = Field(True, description="start an episode with the last sample of each key")
