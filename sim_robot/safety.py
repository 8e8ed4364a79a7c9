"""The robot's command gate: a robot never moves on an invalid command.

Checks, in order: finite values, joint limits (clamp, and say so), implausible jumps
from the measured position (reject). Accepted targets are then rate-limited to each
joint's velocity limit, so even a valid far target is approached at a safe speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas import FINGER_JOINTS
from sim_robot.model.robot import JOINTS, LOWER, UPPER, VMAX

FINGERS = FINGER_JOINTS


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    target: np.ndarray | None
    reason: str | None = None
    clamped: bool = False


class CommandGate:
    def __init__(self, max_jump_rad: float = 0.35, max_jump_m: float = 0.10):
        self.max_jump = np.array(
            [max_jump_m] + [max_jump_rad] * 7 + [UPPER[8] - LOWER[8] + 1e-6] * 2
        )

    def check(self, position: list[float] | np.ndarray, measured: np.ndarray) -> Verdict:
        q = np.asarray(position, dtype=float)
        if q.shape != LOWER.shape:
            return Verdict(False, None, f"expected {LOWER.size} joints, got {q.size}")
        if not np.all(np.isfinite(q)):
            return Verdict(False, None, "non-finite joint target")
        clamped = np.clip(q, LOWER, UPPER)
        was_clamped = bool(np.any(clamped != q))
        jump = np.abs(clamped - measured)
        bad = np.nonzero(jump > self.max_jump)[0]
        if bad.size:
            i = int(bad[0])
            return Verdict(
                False,
                None,
                f"implausible jump on {JOINTS[i].name}: {jump[i]:.3f} > {self.max_jump[i]:.3f}",
            )
        return Verdict(
            True, clamped, "clamped to joint limits" if was_clamped else None, was_clamped
        )


def rate_limit(current: np.ndarray, goal: np.ndarray, dt: float) -> np.ndarray:
    """Move `current` toward `goal` by at most each joint's velocity limit times dt."""
    step = np.clip(goal - current, -VMAX * dt, VMAX * dt)
    return current + step
