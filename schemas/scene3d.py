"""Foxglove's 3D-panel messages, as written into episode files (not on Zenoh):
foxglove.FrameTransforms (the robot's link frames) and foxglove.SceneUpdate (table,
bottles and the robot's shapes). Field names follow Foxglove's schemas, so its 3D panel
reads them as they are."""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Message, Time


class _Part(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Vector3(_Part):
    x: float
    y: float
    z: float


class Quaternion(_Part):
    x: float
    y: float
    z: float
    w: float


class FoxPose(_Part):
    position: Vector3
    orientation: Quaternion


class Color(_Part):
    r: float
    g: float
    b: float
    a: float = 1.0


class FrameTransform(_Part):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class FrameTransforms(Message):
    SCHEMA_NAME: ClassVar[str] = "foxglove.FrameTransforms"

    transforms: list[FrameTransform]


class CubePrimitive(_Part):
    pose: FoxPose
    size: Vector3
    color: Color


class SpherePrimitive(_Part):
    pose: FoxPose
    size: Vector3
    color: Color


class CylinderPrimitive(_Part):
    pose: FoxPose
    size: Vector3
    bottom_scale: float = 1.0
    top_scale: float = 1.0
    color: Color


class SceneEntity(_Part):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time = Field(default_factory=lambda: Time(sec=0, nsec=0))  # 0: forever
    frame_locked: bool = False
    metadata: list[dict] = Field(default_factory=list)
    arrows: list[dict] = Field(default_factory=list)
    cubes: list[CubePrimitive] = Field(default_factory=list)
    spheres: list[SpherePrimitive] = Field(default_factory=list)
    cylinders: list[CylinderPrimitive] = Field(default_factory=list)
    lines: list[dict] = Field(default_factory=list)
    triangles: list[dict] = Field(default_factory=list)
    texts: list[dict] = Field(default_factory=list)
    models: list[dict] = Field(default_factory=list)


class SceneUpdate(Message):
    SCHEMA_NAME: ClassVar[str] = "foxglove.SceneUpdate"

    deletions: list[dict] = Field(default_factory=list)
    entities: list[SceneEntity]
