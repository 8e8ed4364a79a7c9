"""One recovery, start to end, on its own thread.

checks (robot and a policy server alive) -> claim control for the policy -> start it
-> stage detectors on every tick -> succeeded; or escalate: stop the policy, release
its control (the robot holds), HandoverRequest with stage and evidence, wait for the
operator -> resolved_by_operator or failed. Escalation is immediate when the policy
server's liveliness goes away or its status reports invalid output or an error.
An operator may also hand the task back ("finish this for me", HandoverResponse
`handback` with a stage): the supervisor takes control back, restarts the policy and
its detectors from that stage, and escalates again if they fail again.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from typing import TYPE_CHECKING

from schemas import (
    ClockMode,
    HandoverRequest,
    HandoverResponse,
    HandoverStatus,
    JointCommand,
    JointState,
    Outcome,
    PolicyState,
    RecoveryState,
    Stage,
    Wrench,
    keys,
)
from services.fabric import TypedSubscriber
from services.policy_drive import DriveRefused, PolicyDrive
from services.robot_model import RobotModel
from services.stages import RobotKinematics, StageTracker, TickObservation

if TYPE_CHECKING:
    from services.supervisor.core import Supervisor

log = logging.getLogger(__name__)

TERMINAL = tuple(s.value for s in RecoveryState if s.terminal)
HANDBACK = "handback"  # what _escalate returns when the operator hands the task back


class RecoveryRun:
    def __init__(self, sup: Supervisor, doc: dict):
        self.sup = sup
        self.doc = doc
        self.rid = doc["robot_id"]
        self.cancelled = threading.Event()
        self._latest: dict[str, object] = {}
        self.drive: PolicyDrive | None = None  # the policy's hold on the robot, once checked
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"rec-{doc['id']}")

    def start(self) -> None:
        self.thread.start()

    # ------------------------------------------------------------------ steps
    def _run(self) -> None:
        try:
            outcome = self._recover()
        except Exception as err:  # noqa: BLE001 - never leave a recovery hanging
            log.exception("recovery %s crashed", self.doc["id"])
            if self.drive is not None:
                self.drive.stop()
            outcome = ("failed", f"supervisor error: {type(err).__name__}: {err}")
        state, reason = outcome
        self.sup.finish(self.doc, state, reason)

    def _recover(self) -> tuple[str, str]:
        sup, rid = self.sup, self.rid
        if not sup.robot_alive(rid):
            return "failed", f"robot {rid} is not alive"
        if not sup.wait_policy_server(sup.s.policy_wait_s):
            return "failed", "no policy server is alive"
        ckpt = self.doc.get("checkpoint")
        if not ckpt:
            return "failed", "no checkpoint: pass one or set the supervisor's default checkpoint"
        lockstep = sup.wait_robot_clock(rid, 3.0) == ClockMode.LOCKSTEP
        self.drive = PolicyDrive(
            sup.z, rid, ckpt, lockstep=lockstep, start_timeout_s=sup.s.start_timeout_s
        )
        try:  # the detectors' kinematics: the robot's own description, not the simulator's
            self.kinematics = RobotKinematics(RobotModel.fetch(sup.z, rid, timeout=10.0))
        except Exception as err:  # noqa: BLE001 - no body, no stage detection
            return "failed", f"no description from robot {rid}: {err}"
        subs = self._subscribe()
        try:
            stage = Stage(self.doc.get("from_stage", "pick"))
            # a fresh recovery takes a free robot; one an operator hands over (from_stage,
            # a handback) takes it from the operator's bridge
            preempt = stage != Stage.PICK
            while True:
                try:
                    self.drive.start(preempt)
                except DriveRefused as err:
                    return "failed", str(err)
                preempt = True
                sup.set_state(self.doc, "running")
                outcome = self._watch(subs, stage)
                if outcome[0] != HANDBACK:
                    return outcome
                stage = outcome[1]
        finally:
            for s in subs:
                s.close()

    def _subscribe(self) -> list:
        def keep(name):
            def handler(msg, _key):
                self._latest[name] = msg

            return handler

        z, rid = self.sup.z, self.rid
        self.joints = TypedSubscriber(z, keys.joints(rid), JointState, handler="queue", capacity=64)
        return [
            self.joints,
            TypedSubscriber(z, keys.wrench(rid), Wrench, keep("wrench")),
            TypedSubscriber(z, keys.cmd_joints(rid), JointCommand, keep("cmd")),
        ]

    def _watch(self, subs, start: Stage = Stage.PICK) -> tuple:
        sup = self.sup
        tracker = StageTracker(sup.case_of(self.doc).limits, self.kinematics, start=start)
        self.joints.drain()  # ticks from before this start are not this run's
        t0: int | None = None
        while True:
            if self.cancelled.is_set():
                self.drive.stop()
                return "cancelled", "cancelled by request"
            if not sup.robot_alive(self.rid):
                self.drive.stop_policy()
                return "failed", "robot went offline during the recovery"
            stage = tracker.stage or Stage.PICK
            if not sup.policy_server_alive():
                return self._escalate(stage, "policy server went offline", {})
            ps = sup.policy_status(self.rid)
            if ps is not None and ps.stamp_ns >= self.drive.started_ns:  # not an earlier run's
                if ps.state == PolicyState.ERROR or ps.invalid_outputs > 0:  # a fresh runner
                    return self._escalate(
                        stage,
                        f"policy output invalid: {ps.error or 'invalid chunk'}",
                        {"invalid_outputs": ps.invalid_outputs},
                    )
            got = self.joints.recv(timeout=0.1)
            if got is None:
                continue
            js = got[0]
            w = self._latest.get("wrench")
            if w is None:
                continue
            t0 = js.stamp_ns if t0 is None else t0
            obs = TickObservation.from_messages(
                (js.stamp_ns - t0) / 1e9, js, w, self._latest.get("cmd")
            )
            for ev in tracker.update(obs):
                if ev.kind == "failed":
                    return self._escalate(ev.stage, ev.reason, ev.evidence, ev.t)
                sup.stage_event(self.doc, ev)
            if tracker.done:
                self.drive.stop()
                return "succeeded", "all stages confirmed"

    # ------------------------------------------------------------------ escalation
    def _escalate(self, stage: Stage, why: str, evidence: dict, t: float | None = None) -> tuple:
        """Hand over to an operator; (final state, reason), or (HANDBACK, stage)."""
        sup = self.sup
        if sup.policy_server_alive():
            self.drive.stop_policy()
        self.drive.release()
        self.drive.hand_to_teleop()  # the robot holds position until the operator commands
        hid = f"h-{uuid.uuid4().hex[:10]}"
        responses = TypedSubscriber(
            sup.z, keys.handover_response(self.rid), HandoverResponse, handler="queue"
        )
        try:
            sup.escalate(self.doc, stage, why, evidence, hid, t)
            req = HandoverRequest(
                handover_id=hid,
                recovery_id=self.doc["id"],
                robot_id=self.rid,
                why=why[:1024],
                stage=stage,
                evidence={
                    k: v for k, v in evidence.items() if isinstance(v, (int, float, str, bool))
                },
            )
            end = time.monotonic() + sup.s.handover_timeout_s
            accepted = False
            holder = None  # the operator who accepted: only they may finish or hand back
            watched = False  # the accepting operator announced liveliness: notice it leaving
            last_put = 0.0
            while time.monotonic() < end:
                if self.cancelled.is_set():
                    return "cancelled", "cancelled during handover"
                if not sup.robot_alive(self.rid):
                    return "failed", "robot went offline during the handover"
                if watched and not sup.watcher.is_alive("operator", self.rid):
                    log.warning("operator of %s went away mid-handover; asking again", self.rid)
                    accepted = watched = False
                    holder = None
                    sup.handover_reissued(self.doc)
                if not accepted and time.monotonic() - last_put >= sup.s.handover_repeat_s:
                    sup.pub_handover(self.rid).put(req)  # repeated: a request can be missed
                    last_put = time.monotonic()
                got = responses.recv(timeout=0.2)
                if got is None or got[0].handover_id != hid:
                    continue
                resp = got[0]
                if accepted and resp.operator != holder:
                    log.warning("%s's %s for handover %s ignored: %s holds it",
                                resp.operator, resp.status, hid, holder)  # fmt: skip
                    continue
                if resp.status == HandoverStatus.DECLINED:
                    return "failed", f"operator {resp.operator} declined the handover"
                if resp.status == HandoverStatus.ACCEPTED and not accepted:
                    accepted, holder = True, resp.operator
                    watched = sup.watcher.is_alive("operator", self.rid)
                    sup.handover_accepted(self.doc, resp.operator)
                    end = time.monotonic() + sup.s.handover_timeout_s
                if resp.status == HandoverStatus.HANDBACK and accepted:
                    back = resp.stage or stage
                    sup.handed_back(self.doc, back, resp.operator)
                    return HANDBACK, back
                if resp.status == HandoverStatus.FINISHED:
                    if resp.outcome == Outcome.SUCCESS:
                        return "resolved_by_operator", f"operator {resp.operator} finished it"
                    return "failed", f"operator {resp.operator} could not finish ({resp.outcome})"
            return "failed", "no operator finished the handover in time"
        finally:
            responses.close()
            if sup.robot_alive(self.rid):
                # Handed over, so taken back: the robot holds with no owner, and a teleop
                # bridge that never claims (compose) stops streaming to it.
                self.drive.release(keys.teleop_client_id(self.rid))
