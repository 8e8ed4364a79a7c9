"""Mistakes made on purpose, marked and recovered from, in one session each.

`recorder collect --mistake deep`: a pick that comes down into the table and pushes, the
operator's mark, and the recovery from that contact (lift off, pick, press, place);
`recorder convert --from-mark` keeps only what follows the mark, so the dataset starts
in the contact and teaches the way out of it. `--mistake short`: a press that stops
before the bottle has turned and backs off, the mark, and the recovery (press again,
place). `--mistake nearly`: a press that stops 25-45 deg short of upright on the edge,
the mark, and the recovery (press on, place). Real stack (lockstep sim, cameras), real
conversion."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recorder.align import align, load_episode
from recorder.collect import collect
from recorder.convert import ConvertOptions, convert
from recorder.dataset_format import EPISODES_FILE
from recorder.mcap_io import read_metadata
from services.robot_model import RobotModel, ToolIK
from sim_robot.judge import PLACE_TILT


@pytest.mark.slow
def test_the_deep_mistake_is_marked_and_only_its_recovery_converted(tmp_path):
    res = collect(1, "trained", tmp_path / "ep", seed=1003, mistake="deep")
    assert res[0].outcome == "success", res
    path = Path(res[0].file)
    assert read_metadata(path)["episode"]["outcome"] == "success"

    ep = load_episode(path)
    assert len(ep.marks) == 1
    whole, recovery = align(ep), align(ep, from_mark=True)
    assert recovery.ticks[0] >= ep.marks[0] and len(recovery) < len(whole) - 50

    def force(al, k):
        return float(np.linalg.norm(ep.wrench.values[al.wrench[k]].force))

    def commanded_z(al, k):
        return float(ik.tool_pose(np.array(ep.commands.values[al.action[k]].position))[0][2])

    ik = ToolIK(RobotModel.cached())
    rest = np.median([force(whole, k) for k in range(20)])  # the wrist before the pick
    assert force(recovery, 0) - rest > 30.0, "the recovery does not start in the push"
    assert max(force(whole, k) for k in range(len(whole))) - rest > 30.0
    assert commanded_z(recovery, 25) > commanded_z(recovery, 0) + 0.01, "no lift-off first"

    report = convert([path], ConvertOptions(out=tmp_path / "ds", image_size=(48, 64),
                                            progress=False, from_mark=True))  # fmt: skip
    assert [r.status for r in report.results] == ["converted"]
    record = json.loads((tmp_path / "ds" / EPISODES_FILE).read_text().splitlines()[0])
    assert record["from_mark"] is True and record["frames"] == len(recovery)


def _tilt(ep, k: int) -> float:
    return ep.truth.values[k].pose().tilt_deg


def _marked_recovery(tmp_path, mistake: str):
    """One successful episode of `mistake` (seed 1004), marked once and ending with the
    bottle placed; the episode, its mark and the bottle's tilt at the mark."""
    res = collect(1, "trained", tmp_path / "ep", seed=1004, mistake=mistake)
    assert res[0].outcome == "success", res
    ep = load_episode(Path(res[0].file))
    assert len(ep.marks) == 1
    mark = ep.marks[0]
    assert _tilt(ep, len(ep.truth.values) - 1) < PLACE_TILT, "the recovery did not place it"
    return ep, mark, _tilt(ep, int(ep.truth.zoh(np.array([mark]))[0]))


@pytest.mark.slow
def test_a_short_press_is_marked_and_the_recovery_presses_again(tmp_path):
    ep, mark, tilt_at_mark = _marked_recovery(tmp_path, "short")
    assert 70.0 < tilt_at_mark < 89.0, "not a press that turned the bottle a little"

    def excess(k):  # the wrist's load over what it felt at the mark, lifting a held bottle
        return np.linalg.norm(np.asarray(ep.wrench.values[k].force) - ref)

    first = int(ep.wrench.zoh(np.array([mark]))[0])
    ref = np.asarray(ep.wrench.values[first].force)
    after = range(first, len(ep.wrench.values))
    truth_at = ep.truth.zoh(ep.wrench.stamps)
    turning = [k for k in after if _tilt(ep, int(truth_at[k])) > 30.0]  # not upright yet
    assert max(excess(k) for k in turning) > 8.0, "the recovery never pressed again"
    recovery = align(ep, from_mark=True)
    assert recovery.ticks[0] >= mark and len(recovery) < len(align(ep)) - 50


@pytest.mark.slow
def test_a_nearly_finished_press_is_marked_and_the_recovery_presses_on(tmp_path):
    ep, _mark, tilt_at_mark = _marked_recovery(tmp_path, "nearly")
    assert 15.0 < tilt_at_mark < 37.0, "not stopped short"

    # pressing on: the tool goes on down from the mark, and the bottle comes upright in
    # the hand before the tool first rises (a set-down would lift it off the edge first)
    ik = ToolIK(RobotModel.cached())
    recovery = align(ep, from_mark=True)
    z = [float(ik.tool_pose(np.array(ep.commands.values[recovery.action[k]].position))[0][2])
         for k in range(len(recovery))]  # fmt: skip
    assert min(z[:15]) < z[0] - 0.004, "the recovery did not press on"
    rises = next(k for k in range(1, len(z)) if z[k] > z[0] + 0.002)
    tilts = [_tilt(ep, recovery.truth[k]) for k in range(rises)]
    assert min(tilts) < 12.0, "the bottle was not upright before the hand lifted"
