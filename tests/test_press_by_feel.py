"""`recorder collect --edge-error` and `--press-from`: the operator's eyes misplace the
table's edge, and the press finds by feel what they got wrong.

The policies' presses fail where the edge is further out than nominal (docs/RESULTS.md,
"where the press fails: the table's edge"): pressed from too far back, the bottle needs
a deeper press to turn. Demonstrations pressed from the true edge all meet it at one
place (within 1 mm), so none shows a press placed wrong and finished by feel. These show
the same press from where the eyes put the edge, lowered to the table and pressed until
the wrist feels the turn, so its depth follows the error. `--press-from` sets where,
before the seen edge, the press meets the table. Real lockstep stack, no cameras (they
do not change the physics)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recorder.align import load_episode
from recorder.collect import collect
from recorder.mcap_io import read_metadata
from services.robot_model import RobotModel, ToolIK
from sim_robot.judge import contact_force

SEED = 1005  # its eyes' draw within +-12 mm: the edge seen 10 mm nearer than it is


def _press(path: Path) -> tuple[float, float]:
    """(mm: the commanded tool's x off the true edge when the held bottle meets the table
    for the press, m: the lowest commanded tool height of the episode, the press's end)."""
    ep = load_episode(path)
    edge = float(read_metadata(path)["episode"]["scene_table_edge_x"])
    ik = ToolIK(RobotModel.cached())
    idx = np.maximum(ep.commands.zoh(ep.truth.stamps), 0)
    tool = [ik.tool_pose(np.array(ep.commands.values[i].position))[0] for i in idx]
    clear = 0  # ticks the bottle has been off the table (lifted in the hand)
    for k, truth in enumerate(ep.truth.values):
        if contact_force(truth, "bottle_0", "table") <= 0:
            clear += 1
        elif clear > 25:
            return 1000 * (tool[k][0] - edge), min(float(t[2]) for t in tool)
        else:
            clear = 0
    raise AssertionError("the bottle never came back down on the table")


@pytest.mark.slow
def test_a_misplaced_edge_moves_the_press_and_the_feel_takes_it_deeper(tmp_path):
    true = collect(1, "trained", tmp_path / "true", seed=SEED, cameras=False)
    off = collect(1, "trained", tmp_path / "off", seed=SEED, cameras=False, edge_error_mm=12)
    assert true[0].outcome == "success" and off[0].outcome == "success", (true, off)
    x_true, low_true = _press(Path(true[0].file))
    x_off, low_off = _press(Path(off[0].file))
    assert -37.0 < x_true < -33.0, "the press is not placed from the true edge"
    assert -13.0 < x_off - x_true < -7.0, "the eyes' error did not move the press"
    assert low_off < low_true - 0.005, "pressed from further back, it went no deeper"


@pytest.mark.slow
def test_press_from_places_the_press_nearer_the_edge_and_still_stands_it(tmp_path):
    """`--press-from 27`: the middle of the 20-40 mm window the demonstrator's press
    works from (docs/RESULTS.md), where every earlier dataset pressed from 35 mm."""
    near = collect(1, "trained", tmp_path, seed=SEED, cameras=False, press_from_mm=27)
    assert near[0].outcome == "success", near
    x, _ = _press(Path(near[0].file))
    assert -29.0 < x < -25.0, f"the press met the table {-x:.1f} mm before the edge, not 27"


@pytest.mark.parametrize(("option", "value"), [("--edge-error", "40"), ("--press-from", "60")])
def test_collect_refuses_a_press_beyond_the_table(tmp_path, option, value):
    proc = subprocess.run(
        [sys.executable, "-m", "recorder", "collect", option, value, "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and option in proc.stderr, proc.stderr[-2000:]
    assert not list(tmp_path.glob("*.mcap"))
