"""Signals the stage detectors derive from joints and wrench: kinematics and filtering."""

from __future__ import annotations

import mujoco
import numpy as np

from sim_robot.model import robot
from sim_robot.model.world import scene_xml


class RobotKinematics:
    """Forward kinematics of Ghost from its joint vector (the robot's own description).

    Gives the tool position and the wrist F/T sensor's rotation, so a wrench in the
    sensor frame can be compared with the payload's weight in the world frame.
    """

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_string(scene_xml([]))
        self.data = mujoco.MjData(self.model)
        self._tool = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.TOOL_SITE)
        self._ft = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.FT_SITE)
        self._qadr = [
            self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, j.name)]
            for j in robot.JOINTS
        ]

    def update(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (3,) and F/T sensor rotation (3, 3, sensor to world) at q."""
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        tool = self.data.site_xpos[self._tool].copy()
        rot = self.data.site_xmat[self._ft].reshape(3, 3).copy()
        return tool, rot


class LowPass:
    """First-order low-pass (exponential) filter at a fixed tick period."""

    def __init__(self, tau_s: float, dt_s: float):
        self.alpha = min(1.0, dt_s / max(tau_s, 1e-9))
        self.value: np.ndarray | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        self.value = x.copy() if self.value is None else self.value + self.alpha * (x - self.value)
        return self.value


class Hold:
    """True once a condition has held continuously for `seconds`."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.since: float | None = None

    def __call__(self, condition: bool, t: float) -> bool:
        if not condition:
            self.since = None
            return False
        if self.since is None:
            self.since = t
        return t - self.since >= self.seconds
