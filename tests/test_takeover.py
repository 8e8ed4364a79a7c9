"""Where the scripted operator takes a task up, from one truth sample (no processes)."""

from __future__ import annotations

import pytest

from schemas import Contact, ObjectPose, SimTruth
from services.teleop.scripted import holds, in_hand_stage, takeover_stage
from sim_robot.model.bottles import TRAINED_KINDS


def truth(tilt: float, held: bool = False, table: bool = True, z: float = 0.80) -> SimTruth:
    contacts = [Contact(a="bottle_0", b="table", normal_force=3.0)] if table else []
    if held:
        contacts += [Contact(a="bottle_0", b=f, normal_force=6.0)
                     for f in ("finger_left", "finger_right")]  # fmt: skip
    bottle = ObjectPose(name="bottle_0", kind=TRAINED_KINDS[0], position=[0.45, 0.0, z],
                        quaternion=[1.0, 0.0, 0.0, 0.0], tilt_deg=tilt)  # fmt: skip
    return SimTruth(objects=[bottle], contacts=contacts)


@pytest.mark.parametrize(
    ("tilt", "held", "table", "z", "start"),
    [
        (90, True, False, 0.90, "press"),  # lifted, lying in the hand: the press's own start
        (90, True, True, 0.78, "pick"),  # a grip on a bottle never lifted: grasp afresh
        (40, True, True, 0.75, "place"),  # half turned in the hand: set it down
        (150, True, False, 0.90, "place"),  # upside down in the hand: set it down
        (5, True, False, 0.85, "place"),  # upright in the hand
        (3, False, True, 0.80, "release"),  # standing on its own: only the hand to take away
        (25, False, True, 0.80, "pick"),  # leaning, not held
        (90, False, True, 0.77, "pick"),
        (3, False, False, 0.10, "pick"),  # standing on the floor is not done
    ],
)
def test_the_takeover_starts_from_what_the_eyes_see(tilt, held, table, z, start):
    t = truth(tilt, held, table, z)
    assert holds(t) == held
    assert takeover_stage(t) == start


def test_a_handback_takes_up_the_task_as_the_stand_in_always_did():
    """The from-Press evaluation's lead-in and handbacks keep their old rules, so
    evaluations stay paired by seed with the ones before the change."""
    assert takeover_stage(truth(40, held=True), handback=True) == "press"
    assert takeover_stage(truth(90, held=True), handback=True) == "press"
    assert takeover_stage(truth(10, held=True), handback=True) == "place"
    assert takeover_stage(truth(3), handback=True) == "pick"


def test_one_finger_is_not_a_grip():
    t = truth(90)
    t.contacts.append(Contact(a="bottle_0", b="finger_left", normal_force=9.0))
    assert not holds(t)


@pytest.mark.parametrize(
    ("tilt", "stage"),
    [(90, "press"), (72, "press"), (108, "press"), (35, "place"), (5, "place"), (170, "place")],
)
def test_a_picked_bottle_is_pressed_only_when_it_lies_in_the_hand(tilt, stage):
    """After a takeover's pick the stand-in looks again: a bottle that leant at 35 deg was
    picked leaning, and pressing it turned it upside down and off the table (the takeover
    A/B's one loss); it is set down instead, to stand or to lie and be picked again."""
    assert in_hand_stage(tilt) == stage
    assert takeover_stage(truth(tilt, held=True, table=False, z=0.95)) == stage
