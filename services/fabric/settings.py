"""Base for each process's one pydantic-settings model.

Precedence: command-line flags > environment (PNR_<PROCESS>_..., nested with `__`)
> settings file (--config, TOML or JSON) > defaults. pydantic-settings merges the
sources, nested models key by key (a flag's zenoh.connect keeps the file's zenoh.mode).
"""

from __future__ import annotations

from contextvars import ContextVar
from pathlib import Path
from typing import Any, Self

from pydantic import Field, field_validator
from pydantic_settings import (
    BaseSettings,
    JsonConfigSettingsSource,
    PydanticBaseSettingsSource,
    TomlConfigSettingsSource,
)

from schemas import keys
from services.fabric.session import ZenohSettings

# the --config file of the load() in progress (sources are built per class, not per call)
_config_file: ContextVar[Path | None] = ContextVar("config_file", default=None)


class ProcessSettings(BaseSettings):
    robot_id: str = keys.DEFAULT_ROBOT_ID
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings)
    log_level: str = "info"

    @field_validator("robot_id")
    @classmethod
    def _valid_id(cls, v: str) -> str:
        return keys.check_id(v)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources = [init_settings, env_settings, dotenv_settings, file_secret_settings]
        path = _config_file.get()
        if path is not None:
            sources.append(
                TomlConfigSettingsSource(settings_cls, toml_file=path)
                if path.suffix == ".toml"
                else JsonConfigSettingsSource(settings_cls, json_file=path)
            )
        return tuple(sources)

    @classmethod
    def load(cls, config_file: str | Path | None = None, **flags: Any) -> Self:
        """Settings from a file (if any), the environment and the command line's flags. A
        flag passed as None was not given (typer's default for an option left out)."""
        path = Path(config_file) if config_file else None
        if path is not None and not path.is_file():
            raise FileNotFoundError(f"settings file not found: {path}")
        token = _config_file.set(path)
        try:
            return cls(**{k: v for k, v in flags.items() if v is not None})
        finally:
            _config_file.reset(token)
