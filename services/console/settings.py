"""Settings of the operator console (env prefix PNR_CONSOLE_)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from schemas import keys
from services.fabric.settings import ProcessSettings


class ConsoleSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_CONSOLE_", env_nested_delimiter="__")

    host: str = "127.0.0.1"
    port: int = Field(8100, ge=1, le=65535)
    robots: list[str] = Field(default_factory=lambda: ["ghost-01"], min_length=1)
    console_id: str = "console"
    operators_file: Path | None = Field(
        None, description="name:token lines (deploy secrets --operator NAME writes operators.txt)"
    )
    operators: dict[str, str] = Field(
        default_factory=dict, description="name -> token, beside or instead of the file"
    )
    wrench_hz: float = Field(20.0, gt=0, description="wrench samples per second to browsers")
    max_viewers: int = Field(16, ge=1, description="WebSocket clients per robot")
    max_reach_m: float = Field(2.0, gt=0, description="a pose farther from the base is refused")
    xr_scale: float = Field(1.0, gt=0, le=2.0, description="tool metres per controller metre")

    @field_validator("robots")
    @classmethod
    def _valid_ids(cls, v: list[str]) -> list[str]:
        return [keys.check_id(r) for r in v]

    def operator_tokens(self) -> dict[str, str]:
        """Every operator's token: the file's lines, then `operators` (which wins)."""
        tokens: dict[str, str] = {}
        if self.operators_file is not None:
            for n, line in enumerate(self.operators_file.read_text().splitlines(), 1):
                if not line.strip() or line.startswith("#"):
                    continue
                name, sep, token = line.partition(":")
                if not sep or not name or not token:
                    raise ValueError(f"{self.operators_file}:{n}: expected name:token")
                tokens[name.strip()] = token.strip()
        return tokens | self.operators
