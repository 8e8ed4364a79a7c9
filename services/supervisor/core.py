"""The supervisor's state: Zenoh view of the fleet, recovery records, running recoveries."""

from __future__ import annotations

import logging
import threading
import time
import uuid

from schemas import (
    ClockMode,
    HandoverRequest,
    PolicyStatus,
    RecoveryEvent,
    RecoveryEventKind,
    RecoveryState,
    RobotStatus,
    Stage,
    keys,
)
from services.fabric import LivelinessWatcher, TypedPublisher, TypedSubscriber, open_session
from services.stages import StageEvent
from services.supervisor.cases import CASES, Case
from services.supervisor.metrics import SupervisorMetrics
from services.supervisor.recovery import TERMINAL, RecoveryRun
from services.supervisor.settings import SupervisorSettings
from services.supervisor.store import RecoveryStore

log = logging.getLogger(__name__)

ROBOT_KINDS = ("sim_robot", "robot")


class Conflict(Exception):
    pass


class Supervisor:
    def __init__(self, settings: SupervisorSettings):
        self.s = settings
        self.store = RecoveryStore(settings.db_path)
        interrupted = self.store.mark_interrupted()
        if interrupted:
            log.warning("marked interrupted after restart: %s", ", ".join(interrupted))
        self.z = open_session(settings.zenoh)
        self.watcher = LivelinessWatcher(self.z)
        self._robot: dict[str, RobotStatus] = {}
        self._policy: dict[str, PolicyStatus] = {}
        self._subs = [
            TypedSubscriber(self.z, "robot/*/status", RobotStatus, self._on_robot),
            TypedSubscriber(self.z, "policy/*/status", PolicyStatus, self._on_policy),
        ]
        self._pubs: dict[str, TypedPublisher] = {}
        self._lock = threading.RLock()
        self.runs: dict[str, RecoveryRun] = {}
        self.token = None
        self.metrics = SupervisorMetrics(self._subs)
        self.registry = self.metrics.registry

    def start(self) -> None:
        from services.fabric import declare_alive

        self.token = declare_alive(self.z, "supervisor", "supervisor")

    # ------------------------------------------------------------------ fleet view
    def _on_robot(self, msg: RobotStatus, _key: str) -> None:
        self._robot[msg.robot_id] = msg

    def _on_policy(self, msg: PolicyStatus, _key: str) -> None:
        self._policy[msg.robot_id] = msg

    def robot_alive(self, rid: str) -> bool:
        return any(self.watcher.is_alive(kind, rid) for kind in ROBOT_KINDS)

    def robot_clock(self, rid: str) -> ClockMode | None:
        st = self._robot.get(rid)
        return st.clock if st else None

    def wait_robot_clock(self, rid: str, timeout: float) -> ClockMode | None:
        """The robot's clock from its status (1 Hz): wait for one if none was seen yet."""
        end = time.monotonic() + timeout
        while rid not in self._robot and time.monotonic() < end:
            time.sleep(0.05)
        return self.robot_clock(rid)

    def policy_server_alive(self) -> bool:
        return bool(self.watcher.alive("policy_server"))

    def wait_policy_server(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.policy_server_alive():
                return True
            time.sleep(0.05)
        return False

    def policy_status(self, rid: str) -> PolicyStatus | None:
        return self._policy.get(rid)

    def robots(self) -> list[dict]:
        ids = {ident for kind, ident in self.watcher.alive() if kind in ROBOT_KINDS}
        ids |= set(self._robot)
        out = []
        for rid in sorted(ids):
            st = self._robot.get(rid)
            ps = self._policy.get(rid)
            active = self.store.active_for(rid)
            out.append(
                {
                    "robot_id": rid,
                    "alive": self.robot_alive(rid),
                    "mode": st.mode.value if st else None,
                    "owner": st.owner if st else None,
                    "clock": st.clock.value if st else None,
                    "faults": list(st.faults) if st else [],
                    "policy_state": ps.state.value if ps else None,
                    "active_recovery": active["id"] if active else None,
                }
            )
        return out

    def pub_handover(self, rid: str) -> TypedPublisher:
        return self._pub(keys.handover_request(rid), HandoverRequest)

    def _pub(self, key: str, model) -> TypedPublisher:
        with self._lock:
            if key not in self._pubs:
                self._pubs[key] = TypedPublisher(self.z, key, model, drop_when_congested=False)
            return self._pubs[key]

    # ------------------------------------------------------------------ recoveries
    def case_of(self, doc: dict) -> Case:
        return CASES[doc["case"]]

    def create(
        self, robot_id: str, case: str, checkpoint: str | None, from_stage: str = "pick"
    ) -> dict:
        keys.supervisor_recovery(robot_id)  # a robot id no key can carry: refused, not saved
        with self._lock:
            active = self.store.active_for(robot_id)
            if active is not None:
                raise Conflict(f"robot {robot_id} already has an active recovery {active['id']}")
            now = time.time_ns()
            doc = {
                "id": f"r-{uuid.uuid4().hex[:12]}",
                "robot_id": robot_id,
                "case": case,
                "state": RecoveryState.PENDING.value,
                "checkpoint": checkpoint or self.s.checkpoint,
                "created_ns": now,
                "updated_ns": now,
                "reason": None,
                "stages": {st.value: {} for st in Stage},
                "escalation": None,
                "from_stage": from_stage,
                "handbacks": [],
                "events": [],
            }
            self.store.save(doc)
            self.metrics.created.inc()
            self.metrics.active.inc()
            self.event(doc, RecoveryEventKind.CREATED, message=f"case {case}")
            run = RecoveryRun(self, doc)
            self.runs[doc["id"]] = run
        run.start()
        return doc

    def cancel(self, recovery_id: str) -> dict | None:
        doc = self.store.get(recovery_id)
        if doc is None:
            return None
        run = self.runs.get(recovery_id)
        if doc["state"] not in TERMINAL:
            if run is not None and run.thread.is_alive():
                run.cancelled.set()
            else:  # nothing runs it (a crash between saving and starting): end it here
                self.finish(doc, RecoveryState.CANCELLED.value, "cancelled; no run was active")
        return doc

    def set_state(self, doc: dict, state: str, reason: str | None = None) -> None:
        with self._lock:
            doc["state"] = state
            if reason is not None:
                doc["reason"] = reason
            doc["updated_ns"] = time.time_ns()
            self.store.save(doc)

    def event(
        self,
        doc: dict,
        kind: RecoveryEventKind,
        stage: Stage | None = None,
        evidence: dict | None = None,
        message: str = "",
    ) -> None:
        ev = RecoveryEvent(
            recovery_id=doc["id"],
            robot_id=doc["robot_id"],
            kind=kind,
            state=RecoveryState(doc["state"]),
            stage=stage,
            evidence={
                k: v for k, v in (evidence or {}).items() if isinstance(v, (int, float, str, bool))
            },
            message=message[:1024],
        )
        with self._lock:
            doc["events"].append(ev.model_dump(mode="json"))
            doc["updated_ns"] = time.time_ns()
            self.store.save(doc)
        self._pub(keys.supervisor_recovery(doc["robot_id"]), RecoveryEvent).put(ev)

    def stage_event(self, doc: dict, ev: StageEvent) -> None:
        rec = doc["stages"][ev.stage.value]
        if ev.kind == "started":
            rec["started_s"] = ev.t
            self.event(doc, RecoveryEventKind.STAGE_STARTED, ev.stage)
        elif ev.kind == "confirmed":
            rec["confirmed_s"] = ev.at if ev.at is not None else ev.t  # when it happened
            rec["evidence"] = ev.evidence  # decided_after_s: how long after that it was decided
            if rec.get("started_s") is not None:
                self.metrics.stage_seconds.labels(ev.stage.value).observe(
                    max(0.0, rec["confirmed_s"] - rec["started_s"])
                )
            self.event(doc, RecoveryEventKind.STAGE_CONFIRMED, ev.stage, ev.evidence)

    def escalate(
        self, doc: dict, stage: Stage, why: str, evidence: dict, handover_id: str, t: float | None
    ) -> None:
        rec = doc["stages"][stage.value]
        rec["failed_s"] = t
        rec["evidence"] = evidence
        doc["escalation"] = {
            "stage": stage.value,
            "why": why,
            "evidence": evidence,
            "handover_id": handover_id,
            "at_ns": time.time_ns(),
            "operator": None,
        }
        self.metrics.escalations.labels(stage.value).inc()
        self.set_state(doc, RecoveryState.ESCALATED.value, why)
        self.event(doc, RecoveryEventKind.STAGE_FAILED, stage, evidence, why)
        self.event(doc, RecoveryEventKind.ESCALATED, stage, evidence, why)

    def handover_accepted(self, doc: dict, operator: str) -> None:
        doc["escalation"]["operator"] = operator
        self.event(doc, RecoveryEventKind.HANDOVER_ACCEPTED, message=f"operator {operator}")

    def handed_back(self, doc: dict, stage: Stage, operator: str) -> None:
        """The operator handed the task back: the policy goes on from `stage`."""
        doc["handbacks"].append(
            {"stage": stage.value, "operator": operator, "at_ns": time.time_ns()}
        )
        self.event(
            doc,
            RecoveryEventKind.HANDED_BACK,
            stage,
            message=f"operator {operator} handed back to the policy at {stage.value}",
        )

    def handover_reissued(self, doc: dict) -> None:
        doc["escalation"]["operator"] = None
        self.event(
            doc,
            RecoveryEventKind.ESCALATED,
            message="the operator went away mid-handover; handover requested again",
        )

    def finish(self, doc: dict, state: str, reason: str) -> None:
        with self._lock:  # state and its `finished` event are stored together
            doc["state"] = state
            doc["reason"] = reason
            self.event(doc, RecoveryEventKind.FINISHED, message=reason)
        self.metrics.finished.labels(state).inc()
        self.metrics.active.dec()
        took_s = (time.time_ns() - doc["created_ns"]) / 1e9
        self.metrics.recovery_seconds.labels(state).observe(took_s)
        log.info("recovery %s on %s: %s (%s)", doc["id"], doc["robot_id"], state, reason)

    def close(self) -> None:
        for run in list(self.runs.values()):
            run.cancelled.set()
        for run in list(self.runs.values()):
            run.thread.join(timeout=5)
        for sub in self._subs:
            sub.close()
        for pub in self._pubs.values():
            pub.close()
        self.watcher.close()
        if self.token is not None:
            self.token.undeclare()
        self.z.close()
        self.store.close()
