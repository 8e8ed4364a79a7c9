"""Pydantic models of every message in the contract (docs/ARCHITECTURE.md).

Units: radians and metres, newtons and newton-metres, nanosecond stamps.
Every message carries its source stamp and a per-publisher sequence number so a
subscriber can measure latency and count drops. The codec decodes in strict mode:
wrong shapes, NaN/inf, unknown enum values, unknown fields and type coercions
(a number sent as a string) are rejected.
"""

from __future__ import annotations

import base64
import time
from enum import StrEnum
from typing import Annotated, ClassVar, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    model_validator,
)

from schemas.images import image_problem

JOINT_NAMES: tuple[str, ...] = (
    "rail",
    "arm_1",
    "arm_2",
    "arm_3",
    "arm_4",
    "arm_5",
    "arm_6",
    "arm_7",
    "finger_left",
    "finger_right",
)
N_JOINTS = len(JOINT_NAMES)
ARM_JOINTS = slice(0, 8)  # rail + 7 arm joints: what IK moves
FINGER_JOINTS = slice(8, 10)
CONTROL_PERIOD_S = 0.02  # one control tick: joint states and commands at 50 Hz
DEFAULT_TASK = "pick the fallen bottle, press it upright on the table edge, place it standing"

KiB = 1024
MiB = 1024 * KiB

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


def _unit_quaternion(q: list[float]) -> list[float]:
    """A rotation: a zero (or wild) quaternion would turn into NaN downstream."""
    norm = sum(v * v for v in q) ** 0.5
    if not 0.5 <= norm <= 2.0:
        raise ValueError(f"orientation must be a unit quaternion (w, x, y, z), |q| = {norm:.3g}")
    return q


Quat = Annotated[
    list[float],
    Field(min_length=4, max_length=4, description="w, x, y, z (unit; |q| in 0.5..2 accepted)"),
    AfterValidator(_unit_quaternion),
]
JointVector = Annotated[list[float], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
Unit = Annotated[float, Field(ge=0.0, le=1.0)]
Variation = Literal["store", "none"]  # the simulated scene: store variation, or none
Name = Annotated[str, Field(min_length=1, max_length=128)]
# Standard base64 in JSON, as Foxglove reads it (pydantic's own 'base64' is URL-safe).
Base64Bytes = Annotated[
    bytes, PlainSerializer(lambda b: base64.b64encode(b).decode("ascii"), when_used="json")
]
Evidence = dict[Name, float | int | bool | str | None]
# Counters, sequence numbers and nanosecond stamps: what int64 holds (MCAP's stamps are
# u64, numpy and most tools int64); a stamp of 10^30 would stop a recorder mid-episode.
NonNegativeInt = Annotated[int, Field(ge=0, lt=2**63)]


def now_ns() -> int:
    """Wall-clock stamp in nanoseconds (realtime mode's source clock)."""
    return time.time_ns()


class Message(BaseModel):
    """Base of every wire message: strict, JSON on the wire, a named JSON Schema in MCAP."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        val_json_bytes="base64",
    )
    SCHEMA_NAME: ClassVar[str] = ""
    MAX_BYTES: ClassVar[int] = 64 * KiB

    seq: NonNegativeInt = 0


class Stamped(Message):
    """A message whose source stamp is a plain nanosecond field."""

    stamp_ns: NonNegativeInt = Field(default_factory=now_ns)


# ---------------------------------------------------------------- enums


class CommandSource(StrEnum):
    POLICY = "policy"
    TELEOP = "teleop"


class ClockMode(StrEnum):
    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


class RobotMode(StrEnum):
    IDLE = "idle"  # no owner: holds position
    COMMANDED = "commanded"  # owner's commands are being tracked
    HOLDING = "holding"  # watchdog: owner silent, holds position
    FAULT = "fault"


class Stage(StrEnum):
    PICK = "pick"
    PRESS = "press"
    PLACE = "place"


class Outcome(StrEnum):
    SUCCESS = "success"
    FAILURE = "failure"
    ABORTED = "aborted"


class TeleopEvent(StrEnum):
    START = "start"
    STOP = "stop"
    MARK = "mark"


class HandoverStatus(StrEnum):
    ACCEPTED = "accepted"
    DECLINED = "declined"
    FINISHED = "finished"
    HANDBACK = "handback"  # "finish this for me": the policy resumes from `stage`


class PolicyState(StrEnum):
    IDLE = "idle"
    LOADING = "loading"
    RUNNING = "running"
    STOPPED = "stopped"
    ERROR = "error"


class RecoveryState(StrEnum):
    PENDING = "pending"
    RUNNING = "running"
    ESCALATED = "escalated"
    SUCCEEDED = "succeeded"
    RESOLVED_BY_OPERATOR = "resolved_by_operator"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"

    @property
    def terminal(self) -> bool:
        """Over: nothing changes the record after this state."""
        return self not in (RecoveryState.PENDING, RecoveryState.RUNNING, RecoveryState.ESCALATED)


class RecoveryEventKind(StrEnum):
    CREATED = "created"
    STAGE_STARTED = "stage_started"
    STAGE_CONFIRMED = "stage_confirmed"
    STAGE_FAILED = "stage_failed"
    ESCALATED = "escalated"
    HANDOVER_ACCEPTED = "handover_accepted"
    HANDED_BACK = "handed_back"
    FINISHED = "finished"


class ControlAction(StrEnum):
    """CLAIM takes a free robot (or renews one's own claim); PREEMPT takes it from
    another owner (the supervisor's handovers; on a secured router only the supervisor
    may query robot/*/control at all); RELEASE frees it, named by the owner only."""

    CLAIM = "claim"
    PREEMPT = "preempt"
    RELEASE = "release"
    QUERY = "query"


class PolicyAction(StrEnum):
    START = "start"
    STOP = "stop"


# ---------------------------------------------------------------- robot streams


class JointState(Stamped):
    """robot/{rid}/state/joints, 50 Hz. `tick` is the lockstep control tick it opens."""

    SCHEMA_NAME: ClassVar[str] = "pnr.JointState"

    name: Annotated[list[Name], Field(min_length=N_JOINTS, max_length=N_JOINTS)] = Field(
        default_factory=lambda: list(JOINT_NAMES)
    )
    position: JointVector
    velocity: JointVector
    effort: JointVector
    tick: NonNegativeInt | None = None


class Wrench(Stamped):
    """robot/{rid}/state/wrench, 40 Hz, in the wrist sensor frame, tared."""

    SCHEMA_NAME: ClassVar[str] = "pnr.Wrench"

    frame_id: Name = "wrist_ft"
    force: Vec3
    torque: Vec3
    tared: bool = True


class Time(BaseModel):
    model_config = ConfigDict(extra="forbid")
    sec: Annotated[int, Field(ge=0, le=2**63 // 1_000_000_000)]
    nsec: Annotated[int, Field(ge=0, lt=1_000_000_000)]

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


class CompressedImage(Message):
    """robot/{rid}/camera/*: Foxglove's foxglove.CompressedImage, plus our `seq`.

    Foxglove opens these channels natively because the schema name and fields match.
    """

    SCHEMA_NAME: ClassVar[str] = "foxglove.CompressedImage"
    MAX_BYTES: ClassVar[int] = 8 * MiB

    timestamp: Time
    frame_id: Name
    format: Literal["jpeg", "png"] = "jpeg"
    data: Base64Bytes

    @model_validator(mode="after")
    def _sized_like_a_camera(self) -> CompressedImage:
        problem = image_problem(self.data, self.format)
        if problem is not None:
            raise ValueError(problem)
        return self

    @property
    def stamp_ns(self) -> int:
        return self.timestamp.to_ns()

    @classmethod
    def make(cls, stamp_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg") -> CompressedImage:
        return cls(timestamp=Time.from_ns(stamp_ns), frame_id=frame_id, format=fmt, data=data)


class JointCommand(Stamped):
    """robot/{rid}/cmd/joints, 50 Hz: absolute joint targets from the control owner.

    `sender` names the client that claimed control; the robot ignores everyone else.
    In lockstep, `tick` is the control tick this command answers, and `images_wanted`
    False says the sender will not read the camera samples due before the next tick:
    a sim robot started with `lockstep_images = "wanted"` then skips rendering them
    (an evaluation's policy reads images only on the ticks it infers). Real robots and
    realtime clocks ignore both.
    """

    SCHEMA_NAME: ClassVar[str] = "pnr.JointCommand"

    position: JointVector
    source: CommandSource
    sender: Name
    tick: NonNegativeInt | None = None
    images_wanted: bool = True


class RobotStatus(Stamped):
    """robot/{rid}/status, 1 Hz and on change."""

    SCHEMA_NAME: ClassVar[str] = "pnr.RobotStatus"

    robot_id: Name
    mode: RobotMode
    clock: ClockMode
    owner: Name | None = None
    owner_source: CommandSource | None = None
    faults: list[Annotated[str, Field(max_length=512)]] = Field(default_factory=list)
    rejected_commands: NonNegativeInt = 0
    last_reject_reason: Annotated[str, Field(max_length=512)] | None = None
    sim_time_ns: NonNegativeInt = 0
    tick: NonNegativeInt = 0
    scenario_seed: int | None = None
    scenario_split: Literal["trained", "untrained"] | None = None
    scenario_variation: Variation | None = None
    # realtime: p99 lateness of the 50 Hz joint publication since the last 1 Hz status
    loop_late_p99_ms: Annotated[float, Field(ge=0)] | None = None
    # camera frames that were due but not rendered (its worker still busy), since start:
    # a robot short of CPU drops images rather than fall behind its clock
    gripper_frames_skipped: NonNegativeInt = 0
    head_frames_skipped: NonNegativeInt = 0


# ---------------------------------------------------------------- teleop


class Pose(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    position: Vec3
    orientation: Quat


class VrButtons(BaseModel):
    model_config = ConfigDict(extra="forbid")
    engage: bool = False  # clutch: the arm follows the controller only while held
    a: bool = False
    b: bool = False
    menu: bool = False


class VrInput(Stamped):
    """teleop/{rid}/vr, 50-90 Hz: controller pose in the robot base frame."""

    SCHEMA_NAME: ClassVar[str] = "pnr.VrInput"

    pose: Pose
    grip: Unit = 0.0
    trigger: Unit = 0.0  # 0 open ... 1 closed gripper
    buttons: VrButtons = Field(default_factory=VrButtons)
    operator: Name | None = None


class TeleopSession(Stamped):
    """teleop/{rid}/session: episode boundaries and marks, read by the recorder."""

    SCHEMA_NAME: ClassVar[str] = "pnr.TeleopSession"

    event: TeleopEvent
    session_id: Name
    operator: Name
    task: Annotated[str, Field(max_length=512)]
    outcome: Outcome | None = None
    label: Annotated[str, Field(max_length=512)] | None = None
    metadata: dict[Name, float | int | bool | str | None] = Field(default_factory=dict)


# ---------------------------------------------------------------- handover, policy, recovery


class HandoverRequest(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.HandoverRequest"

    handover_id: Name
    recovery_id: Name
    robot_id: Name
    why: Annotated[str, Field(max_length=1024)]
    stage: Stage
    evidence: Evidence = Field(default_factory=dict)


class HandoverResponse(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.HandoverResponse"

    handover_id: Name
    operator: Name
    status: HandoverStatus
    outcome: Outcome | None = None
    stage: Stage | None = None  # handback: the stage the policy takes over at


class PolicyStatus(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.PolicyStatus"

    robot_id: Name
    state: PolicyState
    checkpoint: Annotated[str, Field(max_length=1024)] | None = None
    checkpoint_sha256: Annotated[str, Field(max_length=64)] | None = None
    latency_p50_ms: Annotated[float, Field(ge=0)] | None = None
    latency_p95_ms: Annotated[float, Field(ge=0)] | None = None
    latency_p99_ms: Annotated[float, Field(ge=0)] | None = None
    chunks: NonNegativeInt = 0
    commands_sent: NonNegativeInt = 0
    late_ticks: NonNegativeInt = 0
    invalid_outputs: NonNegativeInt = 0
    error: Annotated[str, Field(max_length=1024)] | None = None


class RecoveryEvent(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.RecoveryEvent"

    recovery_id: Name
    robot_id: Name
    kind: RecoveryEventKind
    state: RecoveryState
    stage: Stage | None = None
    evidence: Evidence = Field(default_factory=dict)
    message: Annotated[str, Field(max_length=1024)] = ""


# ---------------------------------------------------------------- queryables


class ControlRequest(Stamped):
    """robot/{rid}/control query: claim, release or ask who owns the robot."""

    SCHEMA_NAME: ClassVar[str] = "pnr.ControlRequest"

    action: ControlAction
    client_id: Name | None = None
    source: CommandSource | None = None


class ControlReply(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.ControlReply"

    ok: bool
    owner: Name | None = None
    source: CommandSource | None = None
    reason: Annotated[str, Field(max_length=1024)] = ""


class PolicyRunRequest(Stamped):
    """policy/{rid}/run query: start a checkpoint on a robot, or stop it."""

    SCHEMA_NAME: ClassVar[str] = "pnr.PolicyRunRequest"

    action: PolicyAction
    robot_id: Name
    checkpoint: Annotated[str, Field(max_length=1024)] | None = None
    lockstep: bool = False


class PolicyRunReply(Stamped):
    SCHEMA_NAME: ClassVar[str] = "pnr.PolicyRunReply"

    ok: bool
    state: PolicyState
    reason: Annotated[str, Field(max_length=1024)] = ""
    checkpoint_sha256: Annotated[str, Field(max_length=64)] | None = None  # what runs now
