"""REST bodies of the supervisor API (`/v1/...`): the HTTP side of the contract."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from schemas.keys import check_id
from schemas.messages import RecoveryEvent, RecoveryState, Stage

# the one rule for robot ids: what may become a Zenoh key chunk (schemas.keys.check_id)
RobotId = Annotated[str, Field(min_length=1, max_length=64), AfterValidator(check_id)]


class RecoveryCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robot_id: RobotId
    case: Annotated[str, Field(min_length=1, max_length=64)]
    checkpoint: Annotated[str, Field(min_length=1, max_length=1024)] | None = None
    # "finish this for me": an operator holding the bottle asks the policy to go on from
    # press or place; the detectors start there, the stages before count as the operator's
    from_stage: Literal["pick", "press", "place"] = "pick"


class StageRecord(BaseModel):
    started_s: float | None = None
    confirmed_s: float | None = None
    failed_s: float | None = None
    evidence: dict[str, Any] = Field(default_factory=dict)


class Escalation(BaseModel):
    stage: Stage
    why: str
    evidence: dict[str, Any] = Field(default_factory=dict)
    handover_id: str
    at_ns: int
    operator: str | None = None  # who accepted the handover, once someone has


class Handback(BaseModel):
    stage: Stage  # where the policy went on from
    operator: str
    at_ns: int


class RecoveryRecord(BaseModel):
    """One recovery, as the supervisor stores it and the REST API returns it. The
    supervisor's journal is its only writer."""

    id: str
    robot_id: str
    case: str
    state: RecoveryState
    checkpoint: str | None = None
    created_ns: int
    updated_ns: int
    reason: str | None = None
    stages: dict[Stage, StageRecord] = Field(
        default_factory=lambda: {st: StageRecord() for st in Stage}
    )
    escalation: Escalation | None = None
    from_stage: Stage = Stage.PICK
    handbacks: list[Handback] = Field(default_factory=list)
    events: list[RecoveryEvent] = Field(default_factory=list)

    def stage(self, stage: Stage) -> StageRecord:
        return self.stages.setdefault(stage, StageRecord())


class RobotView(BaseModel):
    robot_id: str
    alive: bool
    mode: str | None = None
    owner: str | None = None
    clock: str | None = None
    faults: list[str] = Field(default_factory=list)
    policy_state: str | None = None
    active_recovery: str | None = None


class Problem(BaseModel):
    """An error body as RFC 9457 problem details (`application/problem+json`): `detail` says
    what was wrong; extension members carry what a client acts on (`known` cases,
    validation `errors`)."""

    model_config = ConfigDict(extra="allow")

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    instance: str | None = None
