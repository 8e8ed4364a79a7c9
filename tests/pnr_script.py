"""An open-loop PnR in joint space for physics tests: IK waypoints, stepped in-process.

Reads the lying bottle's start pose (as a human's eyes would), then: approach, grasp,
lift, turn the bottle axis perpendicular to the table edge, press it on the edge
until upright (lowering step by step), lift, place, release, retreat.
"""

from __future__ import annotations

import numpy as np

from services.robot_model import ToolIK, down_rotation
from sim_robot.model.bottles import KINDS
from sim_robot.model.world import TABLE_EDGE_X, TABLE_Z
from sim_robot.physics import TICK_S, GhostSim


class PnrScript:
    def __init__(self, sim: GhostSim, on_tick=None):
        self.sim = sim
        self.ik = ToolIK()
        self.q = sim.targets.copy()
        self.finger = float(self.q[8])
        self.on_tick = on_tick or (lambda: None)
        self.kind = KINDS[sim.scenario.lying.kind]

    def tick(self) -> None:
        self.sim.set_targets(self.q)
        self.sim.step_tick()
        self.on_tick()

    def move(self, pos, yaw: float, duration: float, finger: float | None = None) -> None:
        p0, r0 = self.ik.tool_pose(self.q)
        yaw0 = float(np.arctan2(-r0[0, 1], r0[1, 1]))
        f0 = self.finger
        n = max(1, int(round(duration / TICK_S)))
        for i in range(1, n + 1):
            a = i / n
            a = 3 * a * a - 2 * a * a * a
            p = p0 + (np.asarray(pos, float) - p0) * a
            q = self.ik.solve(self.q, p, down_rotation(yaw0 + (yaw - yaw0) * a), iterations=20)
            if finger is not None:
                self.finger = f0 + (finger - f0) * a
            q[8:] = self.finger
            self.q = q
            self.tick()

    def hold(self, duration: float) -> None:
        for _ in range(int(round(duration / TICK_S))):
            self.tick()

    def pick(self) -> None:
        bottle = self.sim.scenario.lying
        pos, _, _ = self.sim.bottle_pose(0)
        self.move([pos[0], pos[1], pos[2] + 0.12], bottle.yaw, 1.5)
        self.move([pos[0], pos[1], pos[2]], bottle.yaw, 1.0)
        self.move([pos[0], pos[1], pos[2]], bottle.yaw, 0.6, finger=0.0)
        self.hold(0.3)
        self.move([pos[0], pos[1], TABLE_Z + 0.20], bottle.yaw, 1.0)
        self.hold(0.5)

    def press(self, max_steps: int = 70) -> None:
        k = self.kind
        px = TABLE_EDGE_X - 0.035
        self.move([px, 0.0, TABLE_Z + 0.20], 0.0, 1.2)
        z = TABLE_Z + k.radius + 0.03
        self.move([px, 0.0, z], 0.0, 1.0)
        for _ in range(max_steps):
            if self.sim.bottle_pose(0)[2] < 8.0:
                break
            z -= 0.004
            self.move([px, 0.0, z], 0.0, 0.08)
        self.hold(0.3)
        self.px = px

    def place(self, x: float = 0.45) -> None:
        k = self.kind
        self.move([self.px, 0.0, TABLE_Z + k.height / 2 + 0.08], 0.0, 1.0)
        self.move([x, 0.0, TABLE_Z + k.height / 2 + 0.06], 0.0, 1.2)
        self.move([x, 0.0, TABLE_Z + k.height / 2 + 0.005], 0.0, 1.0)
        self.move([x, 0.0, TABLE_Z + k.height / 2 + 0.005], 0.0, 0.6, finger=0.045)
        self.move([x, 0.0, TABLE_Z + k.height / 2 + 0.25], 0.0, 1.2)
