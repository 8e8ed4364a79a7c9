"""What the supervisor sees of the fleet over Zenoh: robots' and policies' status, and who
is alive (robots, the policy server, operators)."""

from __future__ import annotations

import time

import zenoh

from schemas import ClockMode, PolicyStatus, RobotStatus
from services.fabric import LivelinessWatcher, TypedSubscriber

ROBOT_KINDS = ("sim_robot", "robot")


class FleetView:
    def __init__(self, z: zenoh.Session):
        self.watcher = LivelinessWatcher(z)
        self._robot: dict[str, RobotStatus] = {}
        self._policy: dict[str, PolicyStatus] = {}
        self.subscribers = [
            TypedSubscriber(z, "robot/*/status", RobotStatus, self._on_robot),
            TypedSubscriber(z, "policy/*/status", PolicyStatus, self._on_policy),
        ]

    def _on_robot(self, msg: RobotStatus, _key: str) -> None:
        self._robot[msg.robot_id] = msg

    def _on_policy(self, msg: PolicyStatus, _key: str) -> None:
        self._policy[msg.robot_id] = msg

    def robot_ids(self) -> list[str]:
        """Robots alive now or seen in a status since the supervisor started."""
        ids = {ident for kind, ident in self.watcher.alive() if kind in ROBOT_KINDS}
        return sorted(ids | set(self._robot))

    def robot_status(self, rid: str) -> RobotStatus | None:
        return self._robot.get(rid)

    def robot_alive(self, rid: str) -> bool:
        return any(self.watcher.is_alive(kind, rid) for kind in ROBOT_KINDS)

    def wait_robot_clock(self, rid: str, timeout: float) -> ClockMode | None:
        """The robot's clock from its status (1 Hz): wait for one if none was seen yet."""
        end = time.monotonic() + timeout
        while rid not in self._robot and time.monotonic() < end:
            time.sleep(0.05)
        st = self._robot.get(rid)
        return st.clock if st else None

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

    def operator_alive(self, rid: str) -> bool:
        """An operator console announced itself for this robot (and is still there)."""
        return self.watcher.is_alive("operator", rid)

    def close(self) -> None:
        for sub in self.subscribers:
            sub.close()
        self.watcher.close()
