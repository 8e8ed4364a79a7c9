"""The supervisor: its fleet view, its recovery records and the recoveries running now."""

from __future__ import annotations

import logging
import threading
import time
import uuid

from schemas import RecoveryState, Stage, keys
from schemas.rest import RecoveryRecord, RobotView
from services.fabric import declare_alive, open_session
from services.supervisor.cases import CASES
from services.supervisor.fleet import FleetView
from services.supervisor.journal import RecoveryJournal
from services.supervisor.metrics import SupervisorMetrics
from services.supervisor.owed import OwedReleases
from services.supervisor.recovery import RecoveryRun
from services.supervisor.settings import SupervisorSettings
from services.supervisor.store import RecoveryStore

log = logging.getLogger(__name__)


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
        self.fleet = FleetView(self.z)
        self.owed = OwedReleases(self.z, self.fleet)
        self.metrics = SupervisorMetrics(self.fleet.subscribers)
        self.registry = self.metrics.registry
        self.journal = RecoveryJournal(self.z, self.store, self.metrics)
        self._lock = threading.Lock()
        self.runs: dict[str, RecoveryRun] = {}
        self.token = None

    def start(self) -> None:
        self.token = declare_alive(self.z, "supervisor", "supervisor")

    def policy_server_alive(self) -> bool:
        return self.fleet.policy_server_alive()

    def robots(self) -> list[RobotView]:
        out = []
        for rid in self.fleet.robot_ids():
            st = self.fleet.robot_status(rid)
            ps = self.fleet.policy_status(rid)
            active = self.store.active_for(rid)
            out.append(
                RobotView(
                    robot_id=rid,
                    alive=self.fleet.robot_alive(rid),
                    mode=st.mode.value if st else None,
                    owner=st.owner if st else None,
                    clock=st.clock.value if st else None,
                    faults=list(st.faults) if st else [],
                    policy_state=ps.state.value if ps else None,
                    active_recovery=active.id if active else None,
                )
            )
        return out

    def create(
        self, robot_id: str, case: str, checkpoint: str | None, from_stage: str = "pick"
    ) -> RecoveryRecord:
        keys.supervisor_recovery(robot_id)  # a robot id no key can carry: refused, not saved
        with self._lock:
            active = self.store.active_for(robot_id)
            if active is not None:
                raise Conflict(f"robot {robot_id} already has an active recovery {active.id}")
            now = time.time_ns()
            rec = RecoveryRecord(
                id=f"r-{uuid.uuid4().hex[:12]}",
                robot_id=robot_id,
                case=case,
                state=RecoveryState.PENDING,
                checkpoint=checkpoint or self.s.checkpoint,
                created_ns=now,
                updated_ns=now,
                from_stage=Stage(from_stage),
            )
            self.journal.created(rec)
            run = RecoveryRun(
                rec,
                z=self.z,
                fleet=self.fleet,
                owed=self.owed,
                journal=self.journal,
                settings=self.s,
                limits=CASES[case].limits,
            )
            self.runs[rec.id] = run
        run.start()
        return rec

    def cancel(self, recovery_id: str) -> RecoveryRecord | None:
        rec = self.store.get(recovery_id)
        if rec is None:
            return None
        run = self.runs.get(recovery_id)
        if not rec.state.terminal:
            if run is not None and run.thread.is_alive():
                run.cancelled.set()
            else:  # nothing runs it (a crash between saving and starting): end it here
                self.journal.finish(rec, RecoveryState.CANCELLED, "cancelled; no run was active")
        return rec

    def close(self) -> None:
        for run in list(self.runs.values()):
            run.cancelled.set()
        for run in list(self.runs.values()):
            run.thread.join(timeout=5)
        self.owed.close()
        self.fleet.close()
        self.journal.close()
        if self.token is not None:
            self.token.undeclare()
        self.z.close()
        self.store.close()
