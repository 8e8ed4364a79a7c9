"""Base for each process's one pydantic-settings model.

Precedence: command-line flags > environment (PNR_<PROCESS>_..., nested with `__`)
> settings file (--config, TOML or JSON) > defaults.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Self

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings

from schemas import keys
from services.fabric.session import ZenohSettings


class ProcessSettings(BaseSettings):
    robot_id: str = keys.DEFAULT_ROBOT_ID
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    log_level: str = "info"

    @field_validator("robot_id")
    @classmethod
    def _valid_id(cls, v: str) -> str:
        return keys.check_id(v)

    @classmethod
    def load(cls, config_file: str | Path | None = None, **overrides: Any) -> Self:
        """Settings from a file (if any), then the environment, then explicit overrides."""
        data: dict[str, Any] = {}
        if config_file:
            path = Path(config_file)
            if not path.is_file():
                raise FileNotFoundError(f"settings file not found: {path}")
            text = path.read_text()
            data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
        env = cls()  # environment and defaults
        merged = _deep_merge(_deep_merge(data, env.model_dump(exclude_unset=True)), overrides)
        return cls(**merged)


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        elif v is not None:
            out[k] = v
    return out
