"""The recovery records' one writer: each change is stored, and published as a
RecoveryEvent on supervisor/{rid}/recovery, under one lock."""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from schemas import RecoveryEvent, RecoveryEventKind, RecoveryState, Stage, keys
from schemas.rest import Escalation, Handback, RecoveryRecord
from services.fabric import TypedPublisher
from services.stages import StageEvent
from services.supervisor.metrics import SupervisorMetrics
from services.supervisor.store import RecoveryStore

log = logging.getLogger(__name__)


def scalar_evidence(evidence: dict | None) -> dict:
    """What a message (RecoveryEvent, HandoverRequest) carries of the evidence: its plain
    values."""
    return {k: v for k, v in (evidence or {}).items() if isinstance(v, (int, float, str, bool))}


class RecoveryJournal:
    def __init__(self, z: zenoh.Session, store: RecoveryStore, metrics: SupervisorMetrics):
        self.z = z
        self.store = store
        self.metrics = metrics
        self.lock = threading.RLock()
        self._pubs: dict[str, TypedPublisher] = {}

    def created(self, rec: RecoveryRecord) -> None:
        self.store.save(rec)
        self.metrics.created.inc()
        self.metrics.active.inc()
        self.event(rec, RecoveryEventKind.CREATED, message=f"case {rec.case}")

    def set_state(self, rec: RecoveryRecord, state: RecoveryState, reason: str | None = None):
        with self.lock:
            rec.state = state
            if reason is not None:
                rec.reason = reason
            rec.updated_ns = time.time_ns()
            self.store.save(rec)

    def event(
        self,
        rec: RecoveryRecord,
        kind: RecoveryEventKind,
        stage: Stage | None = None,
        evidence: dict | None = None,
        message: str = "",
    ) -> None:
        ev = RecoveryEvent(
            recovery_id=rec.id,
            robot_id=rec.robot_id,
            kind=kind,
            state=rec.state,
            stage=stage,
            evidence=scalar_evidence(evidence),
            message=message[:1024],
        )
        with self.lock:
            rec.events.append(ev)
            rec.updated_ns = time.time_ns()
            self.store.save(rec)
            key = keys.supervisor_recovery(rec.robot_id)
            if key not in self._pubs:
                self._pubs[key] = TypedPublisher(
                    self.z, key, RecoveryEvent, drop_when_congested=False
                )
            pub = self._pubs[key]
        pub.put(ev)

    def stage_event(self, rec: RecoveryRecord, ev: StageEvent) -> None:
        st = rec.stage(ev.stage)
        if ev.kind == "started":
            st.started_s = ev.t
            self.event(rec, RecoveryEventKind.STAGE_STARTED, ev.stage)
        elif ev.kind == "confirmed":
            st.confirmed_s = ev.at if ev.at is not None else ev.t  # when it happened
            st.evidence = ev.evidence  # decided_after_s: how long after that it was decided
            if st.started_s is not None:
                self.metrics.stage_seconds.labels(ev.stage.value).observe(
                    max(0.0, st.confirmed_s - st.started_s)
                )
            self.event(rec, RecoveryEventKind.STAGE_CONFIRMED, ev.stage, ev.evidence)

    def escalated(
        self,
        rec: RecoveryRecord,
        stage: Stage,
        why: str,
        evidence: dict,
        handover_id: str,
        t: float | None,
    ) -> None:
        st = rec.stage(stage)
        st.failed_s = t
        st.evidence = evidence
        rec.escalation = Escalation(
            stage=stage, why=why, evidence=evidence, handover_id=handover_id, at_ns=time.time_ns()
        )
        self.metrics.escalations.labels(stage.value).inc()
        self.set_state(rec, RecoveryState.ESCALATED, why)
        self.event(rec, RecoveryEventKind.STAGE_FAILED, stage, evidence, why)
        self.event(rec, RecoveryEventKind.ESCALATED, stage, evidence, why)

    def handover_accepted(self, rec: RecoveryRecord, operator: str) -> None:
        rec.escalation.operator = operator
        self.event(rec, RecoveryEventKind.HANDOVER_ACCEPTED, message=f"operator {operator}")

    def handed_back(self, rec: RecoveryRecord, stage: Stage, operator: str) -> None:
        """The operator handed the task back: the policy goes on from `stage`."""
        rec.handbacks.append(Handback(stage=stage, operator=operator, at_ns=time.time_ns()))
        self.event(
            rec,
            RecoveryEventKind.HANDED_BACK,
            stage,
            message=f"operator {operator} handed back to the policy at {stage.value}",
        )

    def handover_reissued(self, rec: RecoveryRecord) -> None:
        rec.escalation.operator = None
        self.event(
            rec,
            RecoveryEventKind.ESCALATED,
            message="the operator went away mid-handover; handover requested again",
        )

    def finish(self, rec: RecoveryRecord, state: RecoveryState, reason: str) -> None:
        with self.lock:  # state and its `finished` event are stored together
            rec.state = state
            rec.reason = reason
            self.event(rec, RecoveryEventKind.FINISHED, message=reason)
        self.metrics.finished.labels(state.value).inc()
        self.metrics.active.dec()
        took_s = (time.time_ns() - rec.created_ns) / 1e9
        self.metrics.recovery_seconds.labels(state.value).observe(took_s)
        log.info("recovery %s on %s: %s (%s)", rec.id, rec.robot_id, state.value, reason)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.close()
