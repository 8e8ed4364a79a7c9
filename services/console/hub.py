"""The console's Zenoh side: one RobotDesk per robot.

A desk fans the robot's streams out to the browsers watching it (camera JPEGs as they
are, wrench decimated, status, policy status, recovery events, handover requests) and
takes input from the one operator who holds the robot: the holder of its handover, or
the operator who started a session on it. Everyone else watches.

Teleop input arrives as a controller pose in the browser's frame ("base": already robot
axes, the keyboard and gamepad; "xr": WebXR local-floor, y up and -z ahead). The desk
applies the clutch: while `engage` is held the tool moves from where it was at the
engage by the controller's motion since then, so an operator re-centres by letting go.
What goes out is the same VrInput the VR bridge always followed (teleop/{rid}/vr).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from schemas import (
    CompressedImage,
    HandoverRequest,
    HandoverResponse,
    HandoverStatus,
    JointState,
    Outcome,
    PolicyStatus,
    RecoveryEvent,
    RobotStatus,
    Stage,
    VrButtons,
    VrInput,
    Wrench,
    keys,
)
from services.console.settings import ConsoleSettings
from services.fabric import TypedPublisher, TypedSubscriber, declare_alive
from services.teleop.bridge import matrix_to_quat, quat_to_matrix

log = logging.getLogger(__name__)

CAMERAS = {"head": 0, "gripper": 1}  # first byte of a frame message to the browser
# WebXR local-floor (x right, y up, -z ahead) to the robot base (x ahead, y left, z up)
XR_TO_BASE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
FRAMES = {"base": np.eye(3), "xr": XR_TO_BASE}


class Refused(Exception):
    """An operator's request the desk will not carry out; the text says why."""


@dataclass(eq=False)  # one per browser: identity, not value
class Viewer:
    """One browser on one robot: its queue of events and its latest frame per camera."""

    operator: str
    loop: asyncio.AbstractEventLoop
    events: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(maxsize=500))
    frames: dict[int, bytes] = field(default_factory=dict)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: int = 0

    def push(self, doc: dict) -> None:  # any thread
        self.loop.call_soon_threadsafe(self._push, doc)

    def _push(self, doc: dict) -> None:
        if self.events.full():
            self.events.get_nowait()  # a browser that lags loses old events, not new ones
            self.dropped += 1
        self.events.put_nowait(doc)
        self.wake.set()

    def frame(self, blob: bytes) -> None:  # any thread; only the newest frame counts
        self.loop.call_soon_threadsafe(self._frame, blob)

    def _frame(self, blob: bytes) -> None:
        self.frames[blob[0]] = blob
        self.wake.set()


def matrix_quat(r: np.ndarray) -> list[float]:
    return matrix_to_quat(r).tolist()


def parse_pose(doc: dict, max_reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A browser's controller pose, checked: finite, within reach, a unit quaternion."""
    try:
        p = np.array(doc["position"], dtype=float)
        q = np.array(doc["orientation"], dtype=float)
    except (KeyError, TypeError, ValueError) as err:
        raise Refused(f"pose needs position [x,y,z] and orientation [w,x,y,z]: {err}") from None
    if p.shape != (3,) or q.shape != (4,):
        raise Refused("pose needs position [x,y,z] and orientation [w,x,y,z]")
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise Refused("pose has a non-finite number")
    if np.linalg.norm(p) > max_reach_m:
        raise Refused(f"pose is {np.linalg.norm(p):.2f} m away (limit {max_reach_m} m)")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 0.05:
        raise Refused(f"orientation is not a unit quaternion (norm {n:.3f})")
    return p, quat_to_matrix(q)


def _unit(doc: dict, name: str) -> float:
    v = doc.get(name, 0.0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
        raise Refused(f"{name} must be a number in [0, 1]")
    return float(v)


class RobotDesk:
    """One robot as the console sees it; see the module docstring."""

    def __init__(self, z, rid: str, s: ConsoleSettings, fk):
        self.z, self.rid, self.s, self.fk = z, rid, s, fk
        self.lock = threading.Lock()
        self.viewers: set[Viewer] = set()
        self.tab: Viewer | None = None  # the browser tab whose input drives this robot
        self.mode: str | None = None  # "handover" or "session" while someone holds it
        self.handover: HandoverRequest | None = None
        self.taken_by: str | None = None
        self.status: RobotStatus | None = None
        self.last: dict[str, dict] = {}  # newest of each event kind, for a new viewer
        self.rejected = 0
        self.vr_sent = 0
        self._engaged = False
        self._anchor: tuple | None = None
        self._op_token = None
        self._wrench_next = 0.0
        self.pub_vr = TypedPublisher(z, keys.teleop_vr(rid), VrInput, express=True)
        # a button press is an event, not a sample: never dropped under congestion
        self.pub_buttons = TypedPublisher(
            z, keys.teleop_vr(rid), VrInput, drop_when_congested=False
        )
        self.pub_handover = TypedPublisher(
            z, keys.handover_response(rid), HandoverResponse, drop_when_congested=False
        )
        self.sub_joints = TypedSubscriber(z, keys.joints(rid), JointState, handler="latest")
        self.camera_subs: list[TypedSubscriber] = []  # only while someone watches
        self.subs = [
            TypedSubscriber(z, keys.status(rid), RobotStatus, self._on_status),
            TypedSubscriber(z, keys.wrench(rid), Wrench, self._on_wrench),
            TypedSubscriber(z, keys.handover_request(rid), HandoverRequest, self._on_handover),
            TypedSubscriber(z, keys.supervisor_recovery(rid), RecoveryEvent, self._on_recovery),
            TypedSubscriber(z, keys.policy_status(rid), PolicyStatus, self._on_policy),
        ]

    # ------------------------------------------------------------ out to the browsers
    def _broadcast(self, doc: dict, keep: bool = True) -> None:
        if keep:
            self.last[doc["type"]] = doc
        for v in list(self.viewers):
            v.push(doc)

    def _on_status(self, st: RobotStatus, _k: str) -> None:
        self.status = st
        self._broadcast({"type": "status", **st.model_dump(mode="json")})

    def _on_wrench(self, w: Wrench, _k: str) -> None:
        now = time.monotonic()
        if now < self._wrench_next:
            return
        self._wrench_next = now + 1.0 / self.s.wrench_hz
        self._broadcast({"type": "wrench", "stamp_ns": w.stamp_ns, "force": w.force,
                         "torque": w.torque}, keep=False)  # fmt: skip

    def _on_camera(self, img: CompressedImage, key: str) -> None:
        cam = CAMERAS["gripper" if key.endswith("gripper") else "head"]
        stamp = img.timestamp.sec * 1_000_000_000 + img.timestamp.nsec
        blob = bytes([cam]) + stamp.to_bytes(8, "big") + img.data
        for v in list(self.viewers):
            v.frame(blob)

    def _on_handover(self, req: HandoverRequest, _k: str) -> None:
        with self.lock:
            if self.handover is not None and self.handover.handover_id == req.handover_id:
                return  # the supervisor repeats a request until someone accepts it
            self.handover, self.taken_by = req, None
        self._broadcast({"type": "handover", "taken_by": None, **req.model_dump(mode="json")})

    def _on_recovery(self, ev: RecoveryEvent, _k: str) -> None:
        self._broadcast({"type": "recovery", **ev.model_dump(mode="json")})
        if ev.state.terminal:
            with self.lock:
                if self.handover is not None and self.handover.recovery_id == ev.recovery_id:
                    self._end_handover()

    def _on_policy(self, ps: PolicyStatus, _k: str) -> None:
        self._broadcast({"type": "policy", **ps.model_dump(mode="json")})

    @property
    def holder(self) -> str | None:
        """The operator who holds this robot (from one of their tabs), if anyone."""
        return self.tab.operator if self.tab is not None else None

    def control_doc(self, v: Viewer | None = None) -> dict:
        return {"type": "control", "holder": self.holder, "mode": self.mode,
                "yours": v is not None and v is self.tab, "rejected": self.rejected}  # fmt: skip

    def _control_changed(self) -> None:
        for v in list(self.viewers):  # "yours" differs per tab
            v.push(self.control_doc(v))

    # ------------------------------------------------------------ viewers
    def add_viewer(self, v: Viewer) -> None:
        with self.lock:
            if len(self.viewers) >= self.s.max_viewers:
                raise Refused(f"{self.rid} has {len(self.viewers)} viewers already")
            self.viewers.add(v)
            if not self.camera_subs:  # decoding frames nobody sees would cost a core's share
                self.camera_subs = [
                    TypedSubscriber(self.z, key(self.rid), CompressedImage, self._on_camera)
                    for key in (keys.camera_head, keys.camera_gripper)
                ]
        for doc in list(self.last.values()):
            v.push(doc)
        v.push(self.control_doc(v))

    def remove_viewer(self, v: Viewer) -> None:
        """A closed tab: if its operator held the robot, let go of it (see leave())."""
        with self.lock:
            self.viewers.discard(v)
            if not self.viewers:
                for sub in self.camera_subs:
                    sub.close()
                self.camera_subs = []
        self.leave(v)

    def leave(self, v: Viewer) -> None:
        with self.lock:
            if self.tab is not v:
                return
            if self.mode == "session":
                self._pulse(v.operator, "b")  # stops as a failure; the bridge releases
            else:  # a handover: its operator is gone, so the supervisor asks again
                self.taken_by = None
                self._drop_operator_token(0.0)
            self.tab = self.mode = None
        log.info("%s left %s", v.operator, self.rid)
        self._control_changed()

    # ------------------------------------------------------------ handovers
    def accept(self, v: Viewer, handover_id: str) -> None:
        op = v.operator
        with self.lock:
            h = self.handover
            if h is None or h.handover_id != handover_id:
                raise Refused(f"no open handover {handover_id} on {self.rid}")
            if self.taken_by not in (None, op):
                raise Refused(f"handover {handover_id} is taken by {self.taken_by}")
            if self.tab not in (None, v):
                raise Refused(f"{self.holder} holds {self.rid} (from another tab?)")
            self.taken_by, self.tab, self.mode = op, v, "handover"
            self._engaged = False
            if self._op_token is None:  # the supervisor notices if this operator goes
                self._op_token = declare_alive(self.z, "operator", self.rid)
            self._respond(op, HandoverStatus.ACCEPTED)
        self._broadcast({"type": "handover", "taken_by": op, **h.model_dump(mode="json")})
        self._control_changed()

    def finish(self, v: Viewer, outcome: Outcome) -> None:
        self._close_handover(v, HandoverStatus.FINISHED, outcome=outcome)

    def handback(self, v: Viewer, stage: Stage) -> None:
        self._close_handover(v, HandoverStatus.HANDBACK, stage=stage)

    def _close_handover(self, v: Viewer, status: HandoverStatus, **kw) -> None:
        with self.lock:
            self._held_by(v, "handover")
            self._respond(v.operator, status, **kw)
            self._end_handover()
        self._control_changed()

    def _respond(self, op: str, status: HandoverStatus, **kw) -> None:
        assert self.handover is not None
        self.pub_handover.put(HandoverResponse(handover_id=self.handover.handover_id,
                                               operator=op, status=status, **kw))  # fmt: skip

    def _end_handover(self) -> None:
        if self.mode == "handover":
            self.tab = self.mode = None
        self.handover = self.taken_by = None
        self.last.pop("handover", None)
        self._drop_operator_token(1.0)  # after the supervisor has read the answer
        self._broadcast({"type": "handover_closed"}, keep=False)

    def _drop_operator_token(self, after_s: float) -> None:
        tok, self._op_token = self._op_token, None
        if tok is not None:
            threading.Timer(after_s, tok.undeclare).start()

    def _held_by(self, v: Viewer, mode: str) -> None:
        if self.tab is not v or self.mode != mode:
            have = f"{self.holder} holds it ({self.mode})" if self.holder else "nobody holds it"
            raise Refused(f"this tab of {v.operator} does not hold a {mode} on {self.rid}: {have}")

    # ------------------------------------------------------------ sessions
    def start_session(self, v: Viewer) -> None:
        with self.lock:
            if self.tab is not None:
                raise Refused(f"{self.holder} holds {self.rid} ({self.mode})")
            if self.handover is not None and self.taken_by is None:
                raise Refused(f"{self.rid} has an open handover: accept it instead")
            self.tab, self.mode = v, "session"
            self._engaged = False
            self._pulse(v.operator, "a")  # the bridge starts a session and claims control
        self._control_changed()

    def stop_session(self, v: Viewer, outcome: Outcome) -> None:
        with self.lock:
            self._held_by(v, "session")
            self._pulse(v.operator, "a" if outcome == Outcome.SUCCESS else "b")
            self.tab = self.mode = None
        self._control_changed()

    def mark(self, v: Viewer) -> None:
        with self.lock:
            self._held_by(v, "session")
            self._pulse(v.operator, "menu")

    def _pulse(self, op: str, button: str) -> None:
        """A button press as the bridge sees one: a rising edge, then released."""
        pose = self._tool_pose()
        for pressed in (True, False):
            self._put(pose, VrButtons(**{button: pressed}), 0.0, 0.0, op, self.pub_buttons)

    # ------------------------------------------------------------ teleop input
    def vr(self, v: Viewer, doc: dict) -> None:
        """One controller sample from the holder's tab; refused input moves nothing."""
        try:
            if self.tab is not v:
                raise Refused(f"this tab of {v.operator} does not hold {self.rid}" +
                              (f" ({self.holder} does)" if self.holder else ""))  # fmt: skip
            frame = FRAMES.get(doc.get("frame", "base"))
            if frame is None:
                raise Refused(f"unknown frame {doc.get('frame')!r} (base or xr)")
            p_c, r_c = parse_pose(doc.get("pose") or {}, self.s.max_reach_m)
            trigger, grip = _unit(doc, "trigger"), _unit(doc, "grip")
            engage = doc.get("engage") is True
        except Refused:
            self.rejected += 1
            raise
        with self.lock:
            p_t, r_t = self._tool_pose_matrix()
            if engage and not self._engaged:
                self._anchor = (p_c, r_c, p_t, r_t)
            self._engaged = engage
            if engage and self._anchor is not None:
                p0, r0, pt0, rt0 = self._anchor
                p_goal = pt0 + self.s.xr_scale * frame @ (p_c - p0)
                r_goal = frame @ (r_c @ r0.T) @ frame.T @ rt0
            else:
                p_goal, r_goal = p_t, r_t
            pose = {"position": p_goal.tolist(), "orientation": matrix_quat(r_goal)}
            self._put(pose, VrButtons(engage=engage), trigger, grip, v.operator)

    def _tool_pose_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        js = self.sub_joints.drain()
        if js is None:
            raise Refused(f"no joint state from {self.rid} yet")
        return self.fk(np.array(js.position))

    def _tool_pose(self) -> dict:
        try:
            p, r = self._tool_pose_matrix()
        except Refused:
            return {"position": [0.0, 0.0, 0.0], "orientation": [1.0, 0.0, 0.0, 0.0]}
        return {"position": p.tolist(), "orientation": matrix_quat(r)}

    def _put(
        self, pose: dict, buttons: VrButtons, trigger: float, grip: float, op: str, pub=None
    ) -> None:
        """On the VR stream (drops stale samples), or on `pub` (button pulses: never)."""
        (pub or self.pub_vr).put(VrInput(pose=pose, buttons=buttons, trigger=trigger,
                                         grip=grip, operator=op))  # fmt: skip
        self.vr_sent += 1

    def close(self) -> None:
        for sub in (*self.subs, *self.camera_subs, self.sub_joints):
            sub.close()
        self.pub_vr.close()
        self.pub_buttons.close()
        self.pub_handover.close()
        self._drop_operator_token(0.0)
