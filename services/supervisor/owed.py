"""Control the supervisor handed to a teleop bridge and could not take back.

However a handover ends, the supervisor releases `teleop-{rid}`'s control. When the robot
is gone at that moment (its router restarting, say), the release cannot reach it, and
once the robot is back the bridge would still hold it: the next recovery's claim was
refused ("held by teleop-ghost-01"; seen in CI on 2026-12-18). So the release is owed:
paid as soon as the robot is alive again, and before any new recovery claims it. Only
control the supervisor itself handed over is owed; an operator's own teleop session is
never taken from them.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from schemas import keys
from services.policy_drive import release_control
from services.supervisor.fleet import FleetView

log = logging.getLogger(__name__)


class OwedReleases:
    def __init__(self, z: zenoh.Session, fleet: FleetView, poll_s: float = 0.2):
        self.z, self.fleet, self.poll_s = z, fleet, poll_s
        self._owed: set[str] = set()
        self._lock = threading.Lock()
        self._closed = threading.Event()

    def owe(self, rid: str) -> None:
        """The handover on `rid` ended with the robot gone: release it when it is back."""
        with self._lock:
            if rid in self._owed:
                return
            self._owed.add(rid)
        log.warning("%s is gone: teleop's control is released when it is back", rid)
        threading.Thread(target=self._when_back, args=(rid,), daemon=True).start()

    def owed(self, rid: str) -> bool:
        with self._lock:
            return rid in self._owed

    def settle(self, rid: str) -> None:
        """Release teleop-{rid} now if that is owed and the robot answers."""
        with self._lock:
            if rid not in self._owed or not self.fleet.robot_alive(rid):
                return
            if release_control(self.z, rid, keys.teleop_client_id(rid), timeout=2.0):
                self._owed.discard(rid)
                log.info("%s is back: released the control teleop kept from a handover", rid)

    def _when_back(self, rid: str) -> None:
        while self.owed(rid) and not self._closed.wait(self.poll_s):
            self.settle(rid)  # a no-op until the robot is back

    def close(self) -> None:
        self._closed.set()
