"""Differential IK for the tool frame (mink on the robot's own model).

The teleop bridge (VR controller pose -> joint targets), the scripted operator and tests
that need joint targets for a tool pose. Joint limits are respected; the result is one
joint-space configuration, not a trajectory.
"""

from __future__ import annotations

import copy

import mink
import numpy as np

from schemas import ARM_JOINTS
from services.robot_model.model import RobotModel

ARM = ARM_JOINTS  # the fingers are not IK's business
POSTURE_COST = 1e-3  # pull toward the home posture, against the tool task's 1.0
ELBOW = "arm_4"
# IK keeps this much elbow bend (rad): a straight arm is singular, and a hand held still far
# out let the weak posture pull stretch the elbow into a pose the IK could not leave
# (benchmarks.bench_ik). The robot's own range (-0.2 rad) is unchanged for policies.
ELBOW_BEND_MIN = 0.5


def down_rotation(yaw: float) -> np.ndarray:
    """Tool frame pointing down (tool z = world -z), closing axis (tool y) at `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    # columns: tool x, y, z in world
    return np.array([[-c, -s, 0.0], [-s, c, 0.0], [0.0, 0.0, -1.0]])


class ToolIK:
    def __init__(
        self,
        robot: RobotModel | None = None,
        posture_cost: float = POSTURE_COST,
        elbow_bend_min: float | None = ELBOW_BEND_MIN,
    ) -> None:
        self.robot = robot or RobotModel.cached()
        self.model = self.robot.model
        self.tool = self.robot.desc.tool_frame
        self.config = mink.Configuration(self.model)
        self.task = mink.FrameTask(
            self.tool, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-3
        )
        self.posture = mink.PostureTask(self.model, cost=posture_cost)
        limited = self.model
        if elbow_bend_min is not None:  # a tighter range for the IK only
            limited = copy.copy(self.model)
            rng = limited.jnt_range[limited.joint(ELBOW).id]
            rng[0] = max(rng[0], elbow_bend_min)
        self.limits = [mink.ConfigurationLimit(limited)]

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position and rotation matrix for joint vector q."""
        self.config.update(self.robot.qpos(q))
        t = self.config.get_transform_frame_to_world(self.tool, "site")
        return t.translation(), t.rotation().as_matrix()

    def solve(
        self,
        q: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        iterations: int = 60,
        dt: float = 0.05,
        tol: float = 1e-4,
    ) -> np.ndarray:
        """Joint vector reaching the tool pose from q; fingers unchanged."""
        self.config.update(self.robot.qpos(q))
        self.posture.set_target(self.robot.qpos(self.robot.home))
        target = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(np.asarray(rotation)), np.asarray(position)
        )
        self.task.set_target(target)
        for _ in range(iterations):
            vel = mink.solve_ik(
                self.config, [self.task, self.posture], dt, "daqp", 1e-3, limits=self.limits
            )
            self.config.integrate_inplace(vel, dt)
            if np.linalg.norm(self.task.compute_error(self.config)) < tol:
                break
        out = np.array(q, dtype=float).copy()
        out[ARM] = self.config.q[self.robot.qadr[ARM]]
        return out
