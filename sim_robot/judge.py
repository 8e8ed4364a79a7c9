"""Ground-truth stage judge for evaluation (uses sim truth, which policies never see).

Pick:  the lying bottle is lifted clear of the table, held by both fingers.
Press: after Pick, the held bottle touched the table (the edge press) and its axis
       came within 15 deg of vertical while still held.
Place: after Press, the bottle stands on the table within 10 deg of vertical with no
       finger touching it, stays so for 2 s, and the gripper gets clear of it (6 cm
       beside or above it) in that time. Its moment is when it began to stand
       released (the release), not when the gripper was far enough away.
Any other bottle knocked over (tilt > 30 deg), or the target falling off the
table, fails the trial at once.

Beside the stages it keeps how far a failed Pick got (closest approach of the tool
to the bottle, first finger touch, first two-finger hold), to tell a policy that
never reaches from one that reaches and does not close.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import SimTruth, Stage
from sim_robot.model.bottles import KINDS
from sim_robot.model.world import TABLE_Z

HOLD_N = 1.0  # a finger contact counts above this normal force
LIFT_M = 0.02
PRESS_TILT = 15.0
PLACE_TILT = 10.0
STAND_S = 2.0
KNOCKED_TILT = 30.0
CLEAR_M = 0.06


@dataclass
class JudgeResult:
    stages: dict[str, float | None] = field(
        default_factory=lambda: {s.value: None for s in Stage}
    )  # stage -> time (s) it was achieved
    failure: str | None = None
    last_t: float = 0.0
    closest_m: float | None = None  # tool site to the target's centre
    first_touch_s: float | None = None
    first_hold_s: float | None = None
    # how far the bottle turned in the grasp after Pick: its least tilt while held
    held_tilt_min_deg: float | None = None

    @property
    def reached(self) -> list[str]:
        return [s for s, t in self.stages.items() if t is not None]

    @property
    def success(self) -> bool:
        return self.failure is None and self.stages[Stage.PLACE.value] is not None

    def as_dict(self) -> dict:
        return {
            "stages": dict(self.stages),
            "failure": self.failure,
            "success": self.success,
            "closest_m": self.closest_m,
            "first_touch_s": self.first_touch_s,
            "first_hold_s": self.first_hold_s,
            "held_tilt_min_deg": self.held_tilt_min_deg,
        }


class StageJudge:
    def __init__(self, target: str = "bottle_0", start: Stage = Stage.PICK):
        """`start` later than Pick: judge only the rest (a handback mid-task); the stages
        before it count as done at the first truth sample."""
        self.target = target
        self.start = start
        self.result = JudgeResult()
        self._t0: int | None = None
        self._touched_table_while_held = False
        self._standing_since: float | None = None
        self._cleared = False

    def update(self, truth: SimTruth) -> JudgeResult:
        r = self.result
        if self._t0 is None:
            self._t0 = truth.stamp_ns
            for st in list(Stage)[: list(Stage).index(self.start)]:
                self.result.stages[st.value] = 0.0
        t = (truth.stamp_ns - self._t0) / 1e9
        r.last_t = t
        if r.failure or r.success:
            return r
        objs = {o.name: o for o in truth.objects}
        target = objs.get(self.target)
        if target is None:
            r.failure = f"{self.target} missing from truth"
            return r
        for name, o in objs.items():
            if name != self.target and o.tilt_deg > KNOCKED_TILT:
                r.failure = f"{name} knocked over ({o.tilt_deg:.0f} deg)"
                return r
        table_z = truth.scene.table_z if truth.scene is not None else TABLE_Z
        if target.position[2] < table_z - 0.3:
            r.failure = f"{self.target} fell off the table"
            return r

        held = (
            contact_force(truth, self.target, "finger_left") > HOLD_N
            and contact_force(truth, self.target, "finger_right") > HOLD_N
        )
        fingers = contact_force(truth, self.target, "finger_left") + contact_force(
            truth, self.target, "finger_right"
        )
        on_table = contact_force(truth, self.target, "table") > 0.0
        tilt = target.tilt_deg
        stages = r.stages
        gripper = np.asarray(truth.gripper_position or [np.inf] * 3)
        if truth.gripper_position is not None:
            dist = float(np.linalg.norm(gripper - np.asarray(target.position)))
            r.closest_m = dist if r.closest_m is None else min(r.closest_m, dist)
        if fingers > 0.0 and r.first_touch_s is None:
            r.first_touch_s = t
        if held and r.first_hold_s is None:
            r.first_hold_s = t

        if stages["pick"] is None:
            if held and not on_table and _bottom_above_table(target, table_z) > LIFT_M:
                stages["pick"] = t
            return r
        if held and stages["place"] is None:
            least = r.held_tilt_min_deg
            r.held_tilt_min_deg = tilt if least is None else min(tilt, least)
        if stages["press"] is None:
            if held and on_table:
                self._touched_table_while_held = True
            if held and self._touched_table_while_held and tilt <= PRESS_TILT:
                stages["press"] = t
            return r
        clear = float(np.linalg.norm(gripper[:2] - np.asarray(target.position[:2]))) > CLEAR_M or (
            gripper[2] - _top_z(target) > CLEAR_M
        )
        standing = on_table and tilt <= PLACE_TILT and fingers == 0.0
        if standing:
            if self._standing_since is None:
                self._standing_since = t
            self._cleared = self._cleared or clear
            if t - self._standing_since >= STAND_S and self._cleared:
                stages["place"] = self._standing_since
        else:
            self._standing_since = None
            self._cleared = False
        return r


def contact_force(truth: SimTruth, a: str, b: str) -> float:
    """Normal force between two entities in one truth sample (its pairs are sorted)."""
    key = tuple(sorted((a, b)))
    return sum(c.normal_force for c in truth.contacts if (c.a, c.b) == key)


def end_state(truth: SimTruth, target: str = "bottle_0") -> dict:
    """How one truth sample leaves the target, by Place's rules: `standing` is on the
    table within PLACE_TILT of vertical with no finger on it (a recovery's own report
    says what its detectors believed; this is what happened)."""

    o = truth.pose(target)
    if o is None:
        return {"standing": False, "tilt_deg": None, "on_table": False, "touched": False}
    on_table = contact_force(truth, target, "table") > 0.0
    touched = (
        contact_force(truth, target, "finger_left") + contact_force(truth, target, "finger_right")
        > 0.0
    )
    return {
        "standing": on_table and o.tilt_deg <= PLACE_TILT and not touched,
        "tilt_deg": round(float(o.tilt_deg), 1),
        "on_table": on_table,
        "touched": touched,
    }


def _bottom_above_table(o, table_z: float) -> float:
    kind = KINDS[o.kind]
    tilt = np.radians(min(o.tilt_deg, 180 - o.tilt_deg))
    return o.position[2] - (kind.height / 2 * np.cos(tilt) + kind.radius * np.sin(tilt)) - table_z


def _top_z(o) -> float:
    kind = KINDS[o.kind]
    return o.position[2] + kind.height / 2 + kind.neck_height
