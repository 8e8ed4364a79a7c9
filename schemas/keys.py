"""Zenoh key expressions of the contract, as functions of the robot id."""

from __future__ import annotations

import re
from dataclasses import dataclass

from schemas import messages as m
from schemas import sim
from schemas.description import RobotDescription, RobotDescriptionRequest

DEFAULT_ROBOT_ID = "ghost-01"
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_id(value: str) -> str:
    """Robot ids and process ids become key chunks: no '/', wildcards or spaces."""
    if not _ID.match(value):
        raise ValueError(f"invalid id {value!r}: use letters, digits, '-', '_', '.' (max 64)")
    return value


def joints(rid: str) -> str:
    return f"robot/{check_id(rid)}/state/joints"


def wrench(rid: str) -> str:
    return f"robot/{check_id(rid)}/state/wrench"


def camera_gripper(rid: str) -> str:
    return f"robot/{check_id(rid)}/camera/gripper"


def camera_head(rid: str) -> str:
    return f"robot/{check_id(rid)}/camera/head"


def cmd_joints(rid: str) -> str:
    return f"robot/{check_id(rid)}/cmd/joints"


def control(rid: str) -> str:
    return f"robot/{check_id(rid)}/control"


def description(rid: str) -> str:
    return f"robot/{check_id(rid)}/description"


def status(rid: str) -> str:
    return f"robot/{check_id(rid)}/status"


def sim_reset(rid: str) -> str:
    return f"robot/{check_id(rid)}/sim/reset"


def sim_truth(rid: str) -> str:
    return f"robot/{check_id(rid)}/sim/truth"


def teleop_vr(rid: str) -> str:
    return f"teleop/{check_id(rid)}/vr"


def teleop_session(rid: str) -> str:
    return f"teleop/{check_id(rid)}/session"


def handover_request(rid: str) -> str:
    return f"handover/{check_id(rid)}/request"


def handover_response(rid: str) -> str:
    return f"handover/{check_id(rid)}/response"


def policy_run(rid: str) -> str:
    return f"policy/{check_id(rid)}/run"


def policy_status(rid: str) -> str:
    return f"policy/{check_id(rid)}/status"


POLICY_RUN_ALL = "policy/*/run"


def policy_client_id(rid: str) -> str:
    """The control client id a policy server commands robot `rid` as."""
    return f"policy-{check_id(rid)}"


def teleop_client_id(rid: str) -> str:
    """The control client id the teleop bridge commands robot `rid` as (by default)."""
    return f"teleop-{check_id(rid)}"


def supervisor_recovery(rid: str) -> str:
    return f"supervisor/{check_id(rid)}/recovery"


def alive(kind: str, ident: str) -> str:
    return f"alive/{check_id(kind)}/{check_id(ident)}"


ALIVE_ALL = "alive/**"


@dataclass(frozen=True)
class Topic:
    """A published stream of the contract: its key, message model and nominal rate."""

    name: str
    key_of: object  # Callable[[str], str]
    model: type[m.Message]
    rate_hz: float | None

    def key(self, rid: str) -> str:
        return self.key_of(rid)  # type: ignore[operator]


TOPICS: tuple[Topic, ...] = (
    Topic("joints", joints, m.JointState, 50.0),
    Topic("wrench", wrench, m.Wrench, 40.0),
    Topic("camera_gripper", camera_gripper, m.CompressedImage, 30.0),
    Topic("camera_head", camera_head, m.CompressedImage, 10.0),
    Topic("cmd_joints", cmd_joints, m.JointCommand, 50.0),
    Topic("status", status, m.RobotStatus, 1.0),
    Topic("sim_truth", sim_truth, sim.SimTruth, 10.0),
    Topic("teleop_vr", teleop_vr, m.VrInput, None),
    Topic("teleop_session", teleop_session, m.TeleopSession, None),
    Topic("handover_request", handover_request, m.HandoverRequest, None),
    Topic("handover_response", handover_response, m.HandoverResponse, None),
    Topic("policy_status", policy_status, m.PolicyStatus, None),
    Topic("supervisor_recovery", supervisor_recovery, m.RecoveryEvent, None),
)

# queryables: key function, request model, reply model
QUERYABLES: dict[str, tuple[object, type[m.Message], type[m.Message]]] = {
    "control": (control, m.ControlRequest, m.ControlReply),
    "description": (description, RobotDescriptionRequest, RobotDescription),
    "sim_reset": (sim_reset, sim.SimResetRequest, sim.SimResetReply),
    "policy_run": (policy_run, m.PolicyRunRequest, m.PolicyRunReply),
}


def topic_for_key(key: str, rid: str) -> Topic | None:
    """The topic a concrete key belongs to, for a robot (used by recorder and player)."""
    for topic in TOPICS:
        if topic.key(rid) == key:
            return topic
    return None
