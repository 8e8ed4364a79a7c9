"""The simulator's own keys: what the scene really is (truth, for evaluation and the
scripted operator's eyes) and scenario reset. No real robot serves these; nothing that
would run beside one (detectors, policy, teleop bridge) may read them.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import KiB, Name, NonNegativeInt, Quat, Stamped, Unit, Variation, Vec3


class ObjectPose(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    name: Name
    kind: Name
    position: Vec3
    quaternion: Quat
    tilt_deg: Annotated[float, Field(ge=0.0, le=180.0)]


class Contact(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    a: Name
    b: Name
    normal_force: float


Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]


class SceneTruth(BaseModel):
    """The scene as it really is (store variation), which the robot can only estimate."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    variation: Variation = "none"
    table_z: float  # m, table top
    table_edge_x: float  # m, its front edge
    target_fill: Unit  # the lying bottle, 0..1
    target_mass_kg: Annotated[float, Field(gt=0)]
    friction_table: Annotated[float, Field(gt=0)]  # x the nominal bottle-table friction
    friction_finger: Annotated[float, Field(gt=0)]  # x the nominal bottle-finger friction
    gripper_cam_error: Vec6  # dx dy dz (m), rx ry rz (rad) of the gripper camera
    head_cam_error: Vec6  # dx dy dz (m), dyaw dpitch droll (rad) of the head cameras


class SimTruth(Stamped):
    """robot/{rid}/sim/truth, 10 Hz: for evaluation only, never for policy or detectors."""

    SCHEMA_NAME: ClassVar[str] = "pnr.SimTruth"
    MAX_BYTES: ClassVar[int] = 256 * KiB

    objects: list[ObjectPose]
    contacts: list[Contact] = Field(default_factory=list)
    gripper_position: Vec3 | None = None
    tick: NonNegativeInt | None = None
    scene: SceneTruth | None = None

    def pose(self, name: str = "bottle_0") -> ObjectPose | None:
        """The named object's pose (the task's bottle by default); None when absent."""
        return next((o for o in self.objects if o.name == name), None)


class SimResetRequest(Stamped):
    """robot/{rid}/sim/reset query: load a scenario from a seed (sim only)."""

    SCHEMA_NAME: ClassVar[str] = "pnr.SimResetRequest"

    seed: Annotated[int, Field(ge=0, lt=2**32)]
    split: Literal["trained", "untrained"] = "trained"
    kinds: Annotated[list[Name], Field(max_length=4)] | None = None
    variation: Variation = "store"  # store variation on top of the seed's scene, or none


class SimResetReply(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.SimResetReply"

    ok: bool
    seed: int | None = None
    scenario: dict[Name, Any] = Field(default_factory=dict)
    reason: Annotated[str, Field(max_length=1024)] = ""
