"""Stage detectors on hand-made signal sequences: confirmations, failures, evidence."""

from __future__ import annotations

import numpy as np

from schemas import Stage
from services.stages import StageLimits, StageTracker, TickObservation
from sim_robot.model.robot import HOME

DT = 0.02


class Script:
    """Builds tick observations: fingers, rail height, wrench, command."""

    def __init__(self):
        self.t = 0.0
        self.q = HOME.copy()
        self.cmd = HOME.copy()
        self.force = np.zeros(3)
        self.torque = np.zeros(3)
        self.squeeze = 0.0
        self.moving = True

    def ticks(self, seconds: float, **change):
        n = int(round(seconds / DT))
        for _ in range(n):
            for fn in change.values():
                fn(self)
            vel = np.zeros(10)
            if self.moving:
                vel[0] = 0.05
            eff = np.zeros(10)
            eff[8:10] = -self.squeeze
            yield TickObservation(
                t=self.t,
                position=self.q.copy(),
                velocity=vel,
                effort=eff,
                force=self.force.copy(),
                torque=self.torque.copy(),
                command=self.cmd.copy(),
            )
            self.t += DT


def grasp(sc: Script) -> None:
    sc.q[8:10] = 0.02  # stalled on a 40 mm bottle
    sc.cmd[8:10] = 0.0
    sc.squeeze = 20.0


def rise(rate: float):
    """Raise the tool at about `rate` m/s (arm_2 lifts it by ~0.3 m/rad at HOME)."""

    def step(sc: Script) -> None:
        sc.q[2] -= rate * DT / 0.30
        sc.cmd[2] = sc.q[2]

    return step


def run(tracker: StageTracker, obs) -> list:
    events = []
    for o in obs:
        events += tracker.update(o)
    return events


def picked(tracker: StageTracker, sc: Script) -> list:
    events = run(tracker, sc.ticks(1.0))
    events += run(tracker, sc.ticks(0.5, g=grasp))
    events += run(tracker, sc.ticks(1.0, g=grasp, r=rise(0.05)))
    return events


def test_a_full_pnr_is_tracked_through_every_stage():
    tr, sc = StageTracker(), Script()
    events = picked(tr, sc)
    assert [(e.kind, e.stage) for e in events] == [
        ("started", Stage.PICK),
        ("confirmed", Stage.PICK),
        ("started", Stage.PRESS),
    ]
    pick = events[1]
    assert pick.evidence["lift_mm"] >= 25 and pick.evidence["squeeze_n"] == 20.0
    assert tr.label == 1

    def press(sc):
        sc.force[:] = [-30.0, 0.0, 0.0]
        sc.torque[:] = [0.0, -6.0, 0.0]

    def quiet(sc):
        sc.force[:] = 0.0
        sc.torque[:] = 0.0

    events = run(tr, sc.ticks(0.6, g=grasp, p=press, d=rise(-0.08)))  # the hand goes down
    assert events == [] and tr.stage == Stage.PRESS  # still pressing
    events = run(tr, sc.ticks(0.8, g=grasp, p=quiet))
    assert [(e.kind, e.stage) for e in events] == [
        ("confirmed", Stage.PRESS),
        ("started", Stage.PLACE),
    ]
    assert events[0].evidence["peak_fx_n"] > 20 and events[0].evidence["peak_ty_nm"] > 4
    assert events[0].evidence["travel_mm"] > 30

    def touch(sc):
        sc.force[:] = [0.0, 0.0, 20.0]

    def release(sc):
        sc.force[:] = 0.0
        sc.cmd[8:10] = 0.045
        sc.q[8:10] = np.minimum(sc.q[8:10] + 0.004, 0.045)
        sc.squeeze = 0.0

    run(tr, sc.ticks(0.3, g=grasp, p=touch))
    events = run(tr, sc.ticks(0.4, o=release))
    assert events == []
    events = run(tr, sc.ticks(1.6, o=release, r=rise(0.05)))
    assert [(e.kind, e.stage) for e in events] == [("confirmed", Stage.PLACE)]
    assert events[0].evidence["load_transfer"] is True
    assert tr.done and tr.failure is None and tr.label == 3
    assert set(tr.confirmed) == {"pick", "press", "place"}


def test_a_press_that_settles_without_going_down_is_not_a_press():
    """A touch of the edge (or a press given up after a few millimetres) has a transient
    and then quiet, but the bottle cannot have turned: Press stays open."""
    tr, sc = StageTracker(), Script()
    picked(tr, sc)

    def press(sc):
        sc.force[:] = [-30.0, 0.0, 0.0]
        sc.torque[:] = [0.0, -6.0, 0.0]

    def quiet(sc):
        sc.force[:] = 0.0
        sc.torque[:] = 0.0

    run(tr, sc.ticks(0.3, g=grasp, p=press, d=rise(-0.04)))  # 12 mm down, then it stops
    events = run(tr, sc.ticks(1.0, g=grasp, p=quiet))
    assert events == [] and tr.stage == Stage.PRESS and "press" not in tr.confirmed


def test_a_grasp_lost_during_press_fails_with_evidence():
    tr, sc = StageTracker(), Script()
    picked(tr, sc)

    def slip(sc):
        sc.q[8:10] = 0.001  # fingers closed on nothing: the bottle slipped out

    events = run(tr, sc.ticks(0.5, s=slip))
    assert events[-1].kind == "failed" and events[-1].stage == Stage.PRESS
    assert "grasp lost" in events[-1].reason
    assert events[-1].evidence["aperture_mm"] < 8
    assert tr.done and tr.label == 1


def test_excess_force_fails_the_stage():
    tr, sc = StageTracker(), Script()
    picked(tr, sc)

    def crush(sc):
        sc.force[:] = [150.0, 0.0, 0.0]

    events = run(tr, sc.ticks(0.3, g=grasp, c=crush))
    assert events[-1].kind == "failed" and "excess wrench" in events[-1].reason


def test_deadline_and_empty_closes_fail_pick():
    lim = StageLimits(deadline_s={"pick": 3.0, "press": 20.0, "place": 20.0})
    tr, sc = StageTracker(lim), Script()
    events = run(tr, sc.ticks(4.0))
    assert events[-1].kind == "failed" and "within 3 s" in events[-1].reason

    tr, sc = StageTracker(), Script()

    def close_empty(sc):
        sc.q[8:10] = 0.0
        sc.cmd[8:10] = 0.0

    def reopen(sc):
        sc.q[8:10] = sc.cmd[8:10] = 0.045

    run(tr, sc.ticks(0.5, c=close_empty))
    run(tr, sc.ticks(0.5, o=reopen))
    assert tr.failure is None  # one miss is allowed: the policy may retry
    events = run(tr, sc.ticks(0.5, c=close_empty))
    assert events[-1].kind == "failed" and "closed on nothing 2 times" in events[-1].reason


def test_a_robot_that_stops_moving_is_no_progress():
    tr, sc = StageTracker(), Script()
    sc.moving = False
    events = run(tr, sc.ticks(7.0))
    assert events[-1].kind == "failed" and "no progress" in events[-1].reason
