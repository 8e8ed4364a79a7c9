"""Settings of the VR teleop bridge and the scripted operator."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from schemas import DEFAULT_TASK, keys
from services.fabric.settings import ProcessSettings
from services.robot_model.ik import ELBOW_BEND_MIN


class TeleopSettings(ProcessSettings):
    model_config = SettingsConfigDict(env_prefix="PNR_TELEOP_", env_nested_delimiter="__")

    client_id: str | None = Field(None, description="control client id (default teleop-RID)")
    description_timeout_s: float = Field(
        60.0, gt=0, description="how long to wait at start for the robot's description"
    )
    operator: str = "operator"
    task: str = DEFAULT_TASK
    max_tool_speed: float = Field(0.6, gt=0, description="m/s the tool may follow the VR hand")
    max_tool_turn: float = Field(2.5, gt=0, description="rad/s the tool may turn")
    ik_elbow_bend_min: float = Field(
        ELBOW_BEND_MIN,
        description="rad of elbow bend the IK keeps, away from the straight-arm singularity "
        "(the joint's own -0.2 turns it off; benchmarks.bench_ik)",
    )
    vr_timeout_s: float = Field(0.3, gt=0, description="realtime: VR input older than this holds")
    lockstep_vr_wait_s: float = Field(0.5, gt=0, description="lockstep: wait for the tick's VR")
    release_on_stop: bool = True
    claim_control: bool = Field(
        True,
        description="claim control at session start; false where only the supervisor may "
        "(a secured router: deploy/zenoh/router.json5), which hands control over on escalation",
    )
    scripted: bool = Field(False, description="also run the scripted operator on standby")
    handback_at: Literal["press", "place"] | None = Field(
        None,
        description="scripted operator: do a handover's task up to this stage, then hand it "
        "back to the policy ('finish this for me') instead of finishing it",
    )
    seed: int = 0

    def teleop_id(self) -> str:
        return self.client_id or keys.teleop_client_id(self.robot_id)
