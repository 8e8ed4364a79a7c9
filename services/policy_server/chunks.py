"""Action chunks -> one joint target per tick, and the checks before anything is sent."""

from __future__ import annotations

from collections import deque

import numpy as np


class ActionSchedule:
    """Blends overlapping chunks per tick: ACT's temporal ensembling.

    Every chunk that covers a tick votes for it; weights are exp(-coeff * i) with
    i = 0 for the oldest chunk, so a new chunk eases in instead of jumping.
    """

    def __init__(self, coeff: float = 0.01, max_chunks: int = 16):
        self.coeff = coeff
        self.chunks: deque[tuple[int, np.ndarray]] = deque(maxlen=max_chunks)

    def add(self, anchor_tick: int, actions: np.ndarray) -> None:
        self.chunks.append((anchor_tick, np.asarray(actions, dtype=float)))

    def action(self, tick: int) -> np.ndarray | None:
        while self.chunks and self.chunks[0][0] + len(self.chunks[0][1]) <= tick:
            self.chunks.popleft()  # ended before this tick
        votes = [a[tick - t0] for t0, a in self.chunks if 0 <= tick - t0 < len(a)]
        if not votes:
            return None
        w = np.exp(-self.coeff * np.arange(len(votes)))
        return np.tensordot(w, np.stack(votes), axes=1) / w.sum()

    def last_anchor(self) -> int | None:
        return self.chunks[-1][0] if self.chunks else None

    def clear(self) -> None:
        self.chunks.clear()


def first_action_jump(actions: np.ndarray, current) -> float:
    """How far a chunk's first action moves the rail and arm from where they are (rad;
    the fingers may close far from their position on purpose)."""
    return float(np.max(np.abs(np.asarray(actions)[0, :8] - np.asarray(current)[:8])))


def check_chunk(
    actions: np.ndarray,
    current: np.ndarray,
    max_jump: float,
    margin: float,
    lower: np.ndarray,
    upper: np.ndarray,
) -> str | None:
    """Why a chunk must not be sent (None when it is fine); `lower`/`upper`: the joint
    limits from the robot's description."""
    a = np.asarray(actions, dtype=float)
    if a.ndim != 2 or a.shape[1] != len(lower):
        return f"chunk shape {a.shape}, expected (n, {len(lower)})"
    if not np.all(np.isfinite(a)):
        return "non-finite action (NaN or inf)"
    low, high = lower - margin, upper + margin
    bad = np.where((a < low) | (a > high))
    if len(bad[0]):
        j = int(bad[1][0])
        return f"joint {j} target {a[bad[0][0], j]:.3f} outside [{low[j]:.2f}, {high[j]:.2f}]"
    jump = first_action_jump(a, current)
    if jump > max_jump:
        return f"first action jumps {jump:.2f} rad from the robot (limit {max_jump})"
    return None
