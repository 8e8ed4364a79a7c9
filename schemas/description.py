"""robot/{rid}/description: the robot's model as the robot itself states it.

ROS's robot_description on our fabric: every client (teleop IK, stage detectors, the
policy server's limits, the console) builds its kinematics from what the robot answers,
not from the simulator's code, so the same clients run against a real Ghost driver.
The world (table, bottles) is not in it: that is configuration or perception.
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, ClassVar

from pydantic import Field

from schemas.messages import KiB, Message, Name, Stamped

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4)]  # w, x, y, z


class JointDescription(Message):
    name: Name
    lower: float  # rad or m
    upper: float
    velocity: Annotated[float, Field(gt=0)]  # the most the robot accepts, rad/s or m/s


class CameraDescription(Message):
    """One camera of an image stream, as calibrated (what the robot believes, which can
    differ from where the camera really is)."""

    stream: Name  # the image stream it feeds: gripper, head
    frame: Name  # the camera's name in the MJCF
    parent: Name  # the MJCF body it is mounted on
    pos: Vec3  # camera origin in the parent body, m
    quat: Quat  # camera orientation in the parent body (MuJoCo: looks along -z, y up)
    width: Annotated[int, Field(gt=0, le=8192)]  # pixels of its part of the image
    height: Annotated[int, Field(gt=0, le=8192)]
    fx: Annotated[float, Field(gt=0)]  # pinhole intrinsics, pixels
    fy: Annotated[float, Field(gt=0)]
    cx: float
    cy: float


class RobotDescriptionRequest(Stamped):
    """robot/{rid}/description query (no fields: ask for the current description)."""

    SCHEMA_NAME: ClassVar[str] = "pnr.RobotDescriptionRequest"


class RobotDescription(Stamped):
    """robot/{rid}/description reply."""

    SCHEMA_NAME: ClassVar[str] = "pnr.RobotDescription"
    MAX_BYTES: ClassVar[int] = 1024 * KiB

    robot_id: Name
    mjcf: Annotated[str, Field(min_length=1, max_length=512 * 1024)]  # the robot alone
    joints: Annotated[list[JointDescription], Field(min_length=1, max_length=64)]
    home: list[float]  # a safe joint vector, the IK's posture target
    tool_frame: Name  # MJCF site between the finger pads
    ft_frame: Name  # MJCF site of the wrist force/torque sensor
    finger_joints: Annotated[list[Name], Field(max_length=4)]
    finger_open: float  # finger position (m) of an open gripper
    cameras: Annotated[list[CameraDescription], Field(max_length=16)] = Field(default_factory=list)
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]  # of everything above

    @staticmethod
    def digest(fields: dict) -> str:
        """The content hash: sha256 of the canonical JSON of every field but stamp, seq
        and the hash itself, so a client can tell an unchanged description at a glance."""
        body = {k: v for k, v in fields.items() if k not in ("stamp_ns", "seq", "sha256")}
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()

    def verified(self) -> bool:
        return self.sha256 == self.digest(self.model_dump(mode="json"))
