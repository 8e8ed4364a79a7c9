"""benchmarks.press_by_edge: presses counted by the edge offset each trial's seed drew."""

from __future__ import annotations

import json

from benchmarks.press_by_edge import edge_row, main
from sim_robot.variation import draw


def test_presses_are_counted_by_the_edge_their_seed_drew(tmp_path):
    seeds = range(1_000_000, 1_000_060)
    dx = {s: 1000.0 * draw(s, "trained").table_dx for s in seeds}
    trials = [{"seed": s, "stages": {"pick": 3.0, "press": None if dx[s] > 0 else 9.0,
                                      "place": None}} for s in seeds]  # fmt: skip
    trials.append({"seed": 1_000_060, "stages": {"pick": None, "press": None, "place": None}})
    path = tmp_path / "ev.json"
    path.write_text(json.dumps({"split": "trained", "trials": trials}))

    row = edge_row(path)
    assert sum(row.picked) == 60  # the trial that never picked is not counted
    assert row.pressed[2:] == [0, 0] and row.pressed[:2] == row.picked[:2]
    assert row.failed_mean_mm > 0 > row.pressed_mean_mm and row.p_value < 1e-6
    main([str(path), "--png", str(tmp_path / "p.png")])
    assert (tmp_path / "p.png").stat().st_size > 1000
