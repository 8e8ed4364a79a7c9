"""Signals the stage detectors derive from joints and wrench: kinematics and filtering."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.robot_model import RobotModel


class RobotKinematics:
    """Forward kinematics of the robot from its joint vector, on the robot's own
    description (the robot's model; no world in it, so a moved table changes nothing).

    Gives the tool position and the wrist F/T sensor's rotation, so a wrench in the
    sensor frame can be compared with the payload's weight in the world frame.
    """

    def __init__(self, robot: RobotModel | None = None) -> None:
        self.robot = robot or RobotModel.cached()

    def update(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (3,) and F/T sensor rotation (3, 3, sensor to world) at q."""
        tool, _, ft = self.robot.forward(q)
        return tool, ft


@dataclass(frozen=True)
class Signals:
    """What the detectors read at one tick, derived once from its joints and wrench."""

    q: np.ndarray  # joint positions (rad, m for the fingers)
    cmd: np.ndarray  # the latest commanded positions (q when none came yet)
    new_cmd: bool  # the command changed since the last tick
    tool: np.ndarray  # tool position, world frame (m)
    rot: np.ndarray  # F/T sensor rotation, sensor to world
    f: np.ndarray  # filtered force, sensor frame (N)
    tq: np.ndarray  # filtered torque, sensor frame (N m)
    f_world: np.ndarray  # the force in the world frame
    aperture: float  # finger opening (m, both fingers)
    cmd_aperture: float  # commanded opening
    squeeze: float  # mean finger closing effort (N)
    held: bool  # a grasp on an object has held for the hold time
    empty_closed: bool  # closed, and commanded closed, on nothing
    opening: bool  # commanded open beyond where the fingers are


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
