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

import zenoh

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
from schemas.rest import RecoveryRecord
from services.fabric import TypedPublisher, TypedSubscriber
from services.policy_drive import DriveRefused, PolicyDrive
from services.robot_model import RobotModel
from services.stages import RobotKinematics, StageLimits, StageTracker, TickObservation
from services.supervisor.fleet import FleetView
from services.supervisor.journal import RecoveryJournal, scalar_evidence
from services.supervisor.owed import OwedReleases
from services.supervisor.settings import SupervisorSettings

log = logging.getLogger(__name__)

# How a recovery ends (its final state and why), or, from a handover, the stage an
# operator handed the task back at: the policy goes on from there.
Ending = tuple[RecoveryState, str]
FAILED, SUCCEEDED, CANCELLED = (
    RecoveryState.FAILED,
    RecoveryState.SUCCEEDED,
    RecoveryState.CANCELLED,
)


class RecoveryRun:
    """Reads the fleet, writes its record through the journal, drives the robot through a
    PolicyDrive: nothing else of the supervisor."""

    def __init__(
        self,
        rec: RecoveryRecord,
        *,
        z: zenoh.Session,
        fleet: FleetView,
        owed: OwedReleases,
        journal: RecoveryJournal,
        settings: SupervisorSettings,
        limits: StageLimits,
    ):
        self.rec = rec
        self.rid = rec.robot_id
        self.z, self.fleet, self.journal, self.s, self.limits = z, fleet, journal, settings, limits
        self.owed = owed
        self.cancelled = threading.Event()
        self._latest: dict[str, object] = {}
        self.drive: PolicyDrive | None = None  # the policy's hold on the robot, once checked
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"rec-{rec.id}")

    def start(self) -> None:
        self.thread.start()

    # ------------------------------------------------------------------ steps
    def _run(self) -> None:
        try:
            state, reason = self._recover()
        except Exception as err:  # noqa: BLE001 - never leave a recovery hanging
            log.exception("recovery %s crashed", self.rec.id)
            if self.drive is not None:
                self.drive.stop()
            state, reason = FAILED, f"supervisor error: {type(err).__name__}: {err}"
        self.journal.finish(self.rec, state, reason)

    def _recover(self) -> Ending:
        fleet, rid = self.fleet, self.rid
        if not fleet.robot_alive(rid):
            return FAILED, f"robot {rid} is not alive"
        if not fleet.wait_policy_server(self.s.policy_wait_s):
            return FAILED, "no policy server is alive"
        if not self.rec.checkpoint:
            return FAILED, "no checkpoint: pass one or set the supervisor's default checkpoint"
        lockstep = fleet.wait_robot_clock(rid, 3.0) == ClockMode.LOCKSTEP
        self.drive = PolicyDrive(
            self.z,
            rid,
            self.rec.checkpoint,
            lockstep=lockstep,
            start_timeout_s=self.s.start_timeout_s,
        )
        try:  # the detectors' kinematics: the robot's own description, not the simulator's
            self.kinematics = RobotKinematics(RobotModel.fetch(self.z, rid, timeout=10.0))
        except Exception as err:  # noqa: BLE001 - no body, no stage detection
            return FAILED, f"no description from robot {rid}: {err}"
        subs = self._subscribe()
        try:
            stage = self.rec.from_stage
            # a fresh recovery takes a free robot; one an operator hands over (from_stage,
            # a handback) takes it from the operator's bridge
            preempt = stage != Stage.PICK
            self.owed.settle(rid)  # an earlier handover's control, left with teleop
            while True:
                try:
                    self.drive.start(preempt)
                except DriveRefused as err:
                    return FAILED, str(err)
                preempt = True
                self.journal.set_state(self.rec, RecoveryState.RUNNING)
                ending = self._watch(stage)
                if not isinstance(ending, Stage):
                    return ending
                stage = ending  # handed back: the policy goes on from there
        finally:
            for sub in subs:
                sub.close()

    def _subscribe(self) -> list:
        def keep(name):
            def handler(msg, _key):
                self._latest[name] = msg

            return handler

        z, rid = self.z, self.rid
        self.joints = TypedSubscriber(z, keys.joints(rid), JointState, handler="queue", capacity=64)
        return [
            self.joints,
            TypedSubscriber(z, keys.wrench(rid), Wrench, keep("wrench")),
            TypedSubscriber(z, keys.cmd_joints(rid), JointCommand, keep("cmd")),
        ]

    def _watch(self, start: Stage = Stage.PICK) -> Ending | Stage:
        fleet = self.fleet
        tracker = StageTracker(self.limits, self.kinematics, start=start)
        self.joints.drain()  # ticks from before this start are not this run's
        t0: int | None = None
        while True:
            if self.cancelled.is_set():
                self.drive.stop()
                return CANCELLED, "cancelled by request"
            if not fleet.robot_alive(self.rid):
                self.drive.stop_policy()
                return FAILED, "robot went offline during the recovery"
            stage = tracker.stage or Stage.PICK
            if not fleet.policy_server_alive():
                return self._escalate(stage, "policy server went offline", {})
            ps = fleet.policy_status(self.rid)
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
                self.journal.stage_event(self.rec, ev)
            if tracker.done:
                self.drive.stop()
                return SUCCEEDED, "all stages confirmed"

    # ------------------------------------------------------------------ escalation
    def _escalate(
        self, stage: Stage, why: str, evidence: dict, t: float | None = None
    ) -> Ending | Stage:
        """Hand over to an operator: how the recovery ends, or the stage handed back at."""
        fleet, journal, rec = self.fleet, self.journal, self.rec
        if fleet.policy_server_alive():
            self.drive.stop_policy()
        self.drive.release()
        self.drive.hand_to_teleop()  # the robot holds position until the operator commands
        hid = f"h-{uuid.uuid4().hex[:10]}"
        responses = TypedSubscriber(
            self.z, keys.handover_response(self.rid), HandoverResponse, handler="queue"
        )
        requests = TypedPublisher(
            self.z, keys.handover_request(self.rid), HandoverRequest, drop_when_congested=False
        )
        try:
            journal.escalated(rec, stage, why, evidence, hid, t)
            req = HandoverRequest(
                handover_id=hid,
                recovery_id=rec.id,
                robot_id=self.rid,
                why=why[:1024],
                stage=stage,
                evidence=scalar_evidence(evidence),
            )
            end = time.monotonic() + self.s.handover_timeout_s
            accepted = False
            holder = None  # the operator who accepted: only they may finish or hand back
            watched = False  # the accepting operator announced liveliness: notice it leaving
            last_put = 0.0
            while time.monotonic() < end:
                if self.cancelled.is_set():
                    return CANCELLED, "cancelled during handover"
                if not fleet.robot_alive(self.rid):
                    return FAILED, "robot went offline during the handover"
                if watched and not fleet.operator_alive(self.rid):
                    log.warning("operator of %s went away mid-handover; asking again", self.rid)
                    accepted = watched = False
                    holder = None
                    journal.handover_reissued(rec)
                if not accepted and time.monotonic() - last_put >= self.s.handover_repeat_s:
                    requests.put(req)  # repeated: a request can be missed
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
                    return FAILED, f"operator {resp.operator} declined the handover"
                if resp.status == HandoverStatus.ACCEPTED and not accepted:
                    accepted, holder = True, resp.operator
                    watched = fleet.operator_alive(self.rid)
                    journal.handover_accepted(rec, resp.operator)
                    end = time.monotonic() + self.s.handover_timeout_s
                if resp.status == HandoverStatus.HANDBACK and accepted:
                    back = resp.stage or stage
                    journal.handed_back(rec, back, resp.operator)
                    return back
                if resp.status == HandoverStatus.FINISHED:
                    if resp.outcome == Outcome.SUCCESS:
                        return (
                            RecoveryState.RESOLVED_BY_OPERATOR,
                            f"operator {resp.operator} finished it",
                        )
                    return FAILED, f"operator {resp.operator} could not finish ({resp.outcome})"
            return FAILED, "no operator finished the handover in time"
        finally:
            responses.close()
            requests.close()
            # Handed over, so taken back: the robot holds with no owner, and a teleop
            # bridge that never claims (compose) stops streaming to it.
            if fleet.robot_alive(self.rid):
                self.drive.release(keys.teleop_client_id(self.rid))
            else:
                self.owed.owe(self.rid)  # released when the robot is back
