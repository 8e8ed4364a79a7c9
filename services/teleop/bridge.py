"""VR teleop bridge: VrInput (controller pose, trigger, buttons) -> IK -> JointCommand.

Answers every JointState of the robot (50 Hz; in lockstep, every tick) while it
holds control: the clutch (`engage`) makes the tool follow the controller pose in
the robot base frame, limited to a safe tool speed; the trigger closes the gripper.
Buttons: A starts a session (claims control) or stops it as a success, B stops it
as a failure, menu marks a moment. Sessions are announced as TeleopSession events.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid

import numpy as np
import zenoh

from schemas import (
    CONTROL_PERIOD_S,
    CommandSource,
    ControlAction,
    ControlReply,
    ControlRequest,
    JointCommand,
    JointState,
    Outcome,
    RobotStatus,
    TeleopEvent,
    TeleopSession,
    VrInput,
    keys,
)
from services.fabric import (
    QueryError,
    TypedPublisher,
    TypedSubscriber,
    declare_alive,
    open_session,
    query,
)
from services.robot_model import RobotModel, ToolIK
from services.teleop.settings import TeleopSettings

log = logging.getLogger(__name__)


def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(r, float).reshape(9))
    return q


def rotation_angle(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """The angle (radians) of the rotation that takes r_b to r_a."""
    return float(np.arccos(np.clip((np.trace(r_a @ r_b.T) - 1) / 2, -1.0, 1.0)))


def limit_rotation(r_from: np.ndarray, r_to: np.ndarray, max_angle: float) -> np.ndarray:
    """Rotate from r_from toward r_to by at most max_angle (radians)."""
    delta = r_to @ r_from.T
    angle = rotation_angle(r_to, r_from)
    if angle <= max_angle or angle < 1e-9:
        return r_to
    import mujoco

    axis_angle = np.zeros(3)
    quat = matrix_to_quat(delta)
    mujoco.mju_quat2Vel(axis_angle, quat, 1.0)
    axis = axis_angle / np.linalg.norm(axis_angle)
    step = np.zeros(4)
    mujoco.mju_axisAngle2Quat(step, axis, max_angle)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, step)
    return m.reshape(3, 3) @ r_from


def follow_tick(
    ik: ToolIK,
    q: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    max_speed: float,
    max_turn: float,
) -> np.ndarray:
    """One control tick of the tool following a hand pose: the goal limited to a safe tool
    speed and turn rate, IK from the last command, joint steps within velocity limits."""
    dt = CONTROL_PERIOD_S
    p_now, r_now = ik.tool_pose(q)
    step = position - p_now
    dist = float(np.linalg.norm(step))
    p_goal = position if dist <= max_speed * dt else p_now + step * (max_speed * dt / dist)
    r_goal = limit_rotation(r_now, rotation, max_turn * dt)
    q_ik = ik.solve(q, p_goal, r_goal, iterations=15)
    vmax = ik.robot.vmax  # joint velocity limits, rail too
    return q + np.clip(q_ik - q, -vmax * dt, vmax * dt)


class TeleopBridge:
    def __init__(self, settings: TeleopSettings):
        self.s = settings
        self.rid = settings.robot_id
        self.client_id = settings.teleop_id()
        self.session_id: str | None = None
        self.session_operator = settings.operator
        self.q_cmd: np.ndarray | None = None  # last commanded joint vector
        self.stop_event = threading.Event()
        self._vr: VrInput | None = None
        self._vr_cond = threading.Condition()
        self._buttons = {"a": False, "b": False, "menu": False}
        self._presses: queue.Queue[str] = queue.Queue()  # rising edges, for _button_loop
        self._owner: str | None = None
        self._had_control = False  # this session held the robot (its end is then news)
        self.commands_sent = 0
        self.tick_errors = 0  # ticks a failure left unanswered (the robot holds)
        self.status: RobotStatus | None = None
        z = self.z = open_session(settings.zenoh)
        # the robot's body from the robot itself (robot/{rid}/description), as on hardware
        self.robot = RobotModel.fetch(z, self.rid, timeout=settings.description_timeout_s)
        self.ik = ToolIK(self.robot, elbow_bend_min=settings.ik_elbow_bend_min)
        self.pub_cmd = TypedPublisher(
            z,
            keys.cmd_joints(self.rid),
            JointCommand,
            express=True,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        self.pub_session = TypedPublisher(
            z, keys.teleop_session(self.rid), TeleopSession, drop_when_congested=False
        )
        self.sub_status = TypedSubscriber(z, keys.status(self.rid), RobotStatus, self._on_status)
        self.sub_vr = TypedSubscriber(z, keys.teleop_vr(self.rid), VrInput, self._on_vr)
        self.sub_joints = TypedSubscriber(z, keys.joints(self.rid), JointState, handler="latest")
        self.token = declare_alive(z, "teleop", self.rid)
        threading.Thread(target=self._button_loop, daemon=True, name="buttons").start()

    # ---------------------------------------------------------------- inputs
    def _on_status(self, st: RobotStatus, _k: str) -> None:
        self.status = st
        self._owner = st.owner
        if self.session_id is None:
            return
        if st.owner == self.client_id:
            self._had_control = True
        elif self._had_control:  # taken back, or released by the supervisor
            self._had_control = False
            self._presses.put("control lost")

    def _on_vr(self, vr: VrInput, _k: str) -> None:
        with self._vr_cond:
            self._vr = vr
            self._vr_cond.notify_all()
        pressed = {name: getattr(vr.buttons, name) for name in self._buttons}
        rising = [n for n, v in pressed.items() if v and not self._buttons[n]]
        self._buttons = pressed
        if vr.operator:
            self.session_operator = vr.operator
        for name in rising:
            self._presses.put(name)

    def _button_loop(self) -> None:
        """Presses in the order they came, off the Zenoh thread (they wait on queries):
        a stop pressed while its session's start still claims control comes after it."""
        while not self.stop_event.is_set():
            try:
                name = self._presses.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._button(name)
            except Exception:  # noqa: BLE001 - one press must not end the bridge
                log.exception("button %s failed", name)

    def _button(self, name: str) -> None:
        if name == "a":
            if self.session_id is None:
                self.start_session()
            else:
                self.stop_session(Outcome.SUCCESS)
        elif name == "b" and self.session_id is not None:
            self.stop_session(Outcome.FAILURE)
        elif name == "menu" and self.session_id is not None:
            self._session_event(TeleopEvent.MARK, label="operator mark")
        elif name == "control lost" and self.session_id is not None:
            # A session whose control is gone is over (the supervisor took the robot back,
            # or released it after the robot went offline mid-handover). Left open, the
            # next handover's A stopped it instead of starting one, and that operator
            # drove nothing (CI: a B lost in a router restart).
            if self._owner != self.client_id:
                log.warning("session %s lost control of %s to %s", self.session_id, self.rid,
                            self._owner)  # fmt: skip
                self.stop_session(Outcome.FAILURE, release=False)

    # ---------------------------------------------------------------- sessions
    def _control(self, action: ControlAction) -> ControlReply | None:
        req = ControlRequest(action=action, client_id=self.client_id, source=CommandSource.TELEOP)
        try:
            return query(self.z, keys.control(self.rid), req, ControlReply, timeout=3.0)
        except QueryError as err:
            log.error("control %s failed: %s", action, err)
            return None

    def _session_event(self, event: TeleopEvent, outcome=None, label=None) -> None:
        end = time.monotonic() + 1.5  # the scenario comes from RobotStatus (1 Hz)
        while self.status is None and time.monotonic() < end:
            time.sleep(0.02)
        st = self.status
        meta = {}
        if st is not None:
            meta = {
                "scenario_seed": st.scenario_seed,
                "scenario_split": st.scenario_split,
                "scenario_variation": st.scenario_variation,
            }
        self.pub_session.put(
            TeleopSession(
                stamp_ns=self._now_stamp(),
                event=event,
                session_id=self.session_id or "none",
                operator=self.session_operator,
                task=self.s.task,
                outcome=outcome,
                label=label,
                metadata=meta,
            )
        )

    def start_session(self) -> str:
        self._had_control = False
        self.session_id = f"{self.rid}-{uuid.uuid4().hex[:10]}"
        if self.s.claim_control:
            reply = self._control(ControlAction.CLAIM)
            if reply is None or not reply.ok:
                log.error("could not claim control for the session")
        self.q_cmd = None
        self._session_event(TeleopEvent.START)
        log.info("session %s started by %s", self.session_id, self.session_operator)
        return self.session_id

    def stop_session(self, outcome: Outcome, release: bool = True) -> None:
        """End the session; `release` gives back the control it claimed (not when it has
        none left to give)."""
        if self.session_id is None:
            return
        self._session_event(TeleopEvent.STOP, outcome=outcome)
        log.info("session %s stopped: %s", self.session_id, outcome)
        self.session_id = None
        self._had_control = False
        if release and self.s.release_on_stop and self.s.claim_control:
            self._control(ControlAction.RELEASE)

    def _now_stamp(self) -> int:
        js = self.sub_joints.latest()
        return js.stamp_ns if js is not None else time.time_ns()

    # ---------------------------------------------------------------- control loop
    def run(self) -> None:
        print(f"teleop {self.client_id} ready", flush=True)
        last_tick = None
        while not self.stop_event.is_set():
            got = self.sub_joints.recv(timeout=0.2)
            if got is None:
                continue
            js = got[0]
            if js.tick is not None and js.tick == last_tick:
                continue  # answered already (a lockstep robot repeats tick 0 until owned)
            if self._owner != self.client_id:
                self.q_cmd = None
                last_tick = None
                continue
            last_tick = js.tick
            try:
                self.pub_cmd.put(self.command_for(js))
            except Exception as err:  # noqa: BLE001 - one bad tick must not stop the bridge
                self.tick_errors += 1
                if self.tick_errors <= 20 or self.tick_errors % 500 == 0:
                    log.warning("tick %s not answered (%d): %s", js.tick, self.tick_errors, err)

    def _vr_for(self, js: JointState) -> VrInput | None:
        lockstep = self.status is not None and self.status.clock == "lockstep"
        with self._vr_cond:
            if lockstep:
                end = time.monotonic() + self.s.lockstep_vr_wait_s
                while self._vr is None or self._vr.stamp_ns < js.stamp_ns:
                    remaining = end - time.monotonic()
                    if remaining <= 0:
                        break
                    self._vr_cond.wait(remaining)
                return self._vr
            vr = self._vr
        if vr is None or (time.time_ns() - vr.stamp_ns) / 1e9 > self.s.vr_timeout_s:
            return None
        return vr

    def command_for(self, js: JointState) -> JointCommand:
        """The joint targets for this tick: follow the VR hand, or hold."""
        measured = np.array(js.position)
        q_cmd = self.q_cmd  # a session start resets it from another thread
        if q_cmd is None:
            q_cmd = self.q_cmd = measured.copy()
        vr = self._vr_for(js)
        q = q_cmd.copy()
        if vr is not None and vr.buttons.engage:
            q = follow_tick(
                self.ik,
                q,
                np.array(vr.pose.position),
                quat_to_matrix(vr.pose.orientation),
                self.s.max_tool_speed,
                self.s.max_tool_turn,
            )
        if vr is not None:
            q[8:] = self.robot.finger_open * (1.0 - vr.trigger)
        self.q_cmd = q
        self.commands_sent += 1
        return JointCommand(
            stamp_ns=js.stamp_ns,
            position=q.tolist(),
            source=CommandSource.TELEOP,
            sender=self.client_id,
            tick=js.tick,
        )

    def close(self) -> None:
        self.stop_event.set()
        if self.session_id is not None:
            self.stop_session(Outcome.ABORTED)
        for c in (self.sub_status, self.sub_vr, self.sub_joints, self.pub_cmd, self.pub_session):
            c.close()
        self.token.undeclare()
        self.z.close()
