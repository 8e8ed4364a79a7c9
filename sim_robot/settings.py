"""Settings of the simulated robot process."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from schemas import ClockMode
from services.fabric.settings import ProcessSettings


class SimRobotSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_SIM_", env_nested_delimiter="__")

    clock: ClockMode = ClockMode.REALTIME
    scenario_seed: int = 0
    split: Literal["trained", "untrained"] = "trained"
    variation: Literal["store", "none"] = Field(
        "store", description="store variation on the start scenario (resets say their own)"
    )
    cameras: bool = True
    jpeg_quality: int = Field(85, ge=10, le=100)
    watchdog_s: float = Field(0.1, gt=0, description="hold when the owner is silent this long")
    lockstep_images: Literal["all", "wanted"] = Field(
        "all",
        description="lockstep: render every camera sample (all), or only those the owner "
        "says it will read (wanted: JointCommand.images_wanted; evaluation's setting)",
    )
    lockstep_timeout_s: float = Field(
        1.0, gt=0, description="lockstep: wall time to wait for the owner's answer to a tick"
    )
    lockstep_first_timeout_s: float = Field(
        30.0,
        gt=0,
        description="lockstep: wall time tick 0 waits for its first owner's answer (a "
        "policy server may claim before its checkpoint has loaded), republished meanwhile",
    )
    max_jump_rad: float = Field(0.35, gt=0, description="reject commands further than this")
    max_jump_m: float = Field(0.10, gt=0, description="same, for the rail")
    status_period_s: float = 1.0
    target_interpolation: bool = Field(
        True, description="ramp each tick's joint targets over its physics steps, as drivers do"
    )
    ft_cutoff_hz: float = Field(
        15.0, ge=0, description="wrist sensor anti-alias low-pass cutoff (0: unfiltered)"
    )
