"""Settings of the policy server."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from services.fabric.settings import ProcessSettings


class PolicyServerSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_POLICY_", env_nested_delimiter="__")

    server_id: str = Field("policy-server", description="liveliness id of this server")
    device: str | None = Field(None, description="torch device (default: cuda if present)")
    torch_threads: int = Field(2, ge=1, description="CPU threads for inference")
    replan_ticks: int = Field(10, ge=1, description="a new chunk at most every N ticks")
    inference_nice: int = Field(
        5,
        ge=0,
        le=19,
        description="realtime: how much nicer than the process the inference thread (and "
        "the torch threads it starts) runs, so the 50 Hz control thread and the robot win "
        "the CPU; a chunk is due every replan_ticks and lasts chunk_size ticks, so it has "
        "the slack",
    )
    control_rt_priority: int = Field(
        0,
        ge=0,
        le=98,
        description="realtime: SCHED_FIFO priority of the 50 Hz path (the control thread and "
        "the Zenoh thread that delivers the joint states), so no other thread on the machine "
        "delays a tick; 0: off. Needs CAP_SYS_NICE (root on the robot); refused, the server "
        "logs it once and runs as before",
    )
    ensemble_coeff: float = Field(
        0.01, ge=0, description="temporal ensembling weight exp(-k*i), i=0 the oldest chunk"
    )
    max_jump_rad: float = Field(
        0.6, gt=0, description="first action this far from the robot: invalid"
    )
    limit_margin: float = Field(0.05, ge=0, description="allowed excess over joint limits")
    wrench_input: Literal["live", "mean"] = Field(
        "live",
        description="what an FTACT policy reads as its wrist wrench: live, the robot's; mean, "
        "its training data's mean wrench in every observation (an ablation: the same policy "
        "without force feedback, everything else as it is)",
    )
    description_timeout_s: float = Field(
        30.0, gt=0, description="how long a start waits for the robot's description"
    )
    max_invalid: int = Field(3, ge=1, description="consecutive invalid chunks before error")
    status_period_s: float = Field(0.5, gt=0)
    checkpoint_roots: list[str] = Field(
        default_factory=lambda: ["runs", "models"],
        description="checkpoints load only from under these folders (relative: to the "
        "working directory)",
    )
