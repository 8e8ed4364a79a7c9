"""`trainer eval` / `table`: lockstep trials through the policy server, judged by sim truth."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT
from tests.test_policy_server import checkpoint  # noqa: F401 - the tiny FTACT fixture
from trainer.stats import mcnemar_exact, wilson


def test_wilson_and_mcnemar():
    lo, hi = wilson(5, 5)
    assert hi == 1.0 and lo == pytest.approx(0.566, abs=1e-3)  # the paper's 5/5 is not 100%
    lo, hi = wilson(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0714, abs=1e-3)
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)
    assert mcnemar_exact(3, 3) == 1.0


def test_eval_compare_and_table(checkpoint, tmp_path):  # noqa: F811
    out = tmp_path / "evals" / "tiny.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "trainer",
            "eval",
            "--checkpoint",
            str(checkpoint),
            "--trials",
            "2",
            "--seed",
            "5",
            "--max-sim-s",
            "3",
            "--out",
            str(out),
            "--compare",
            str(checkpoint),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "| Pick | Press | Place | Total |" in proc.stdout and "McNemar p" in proc.stdout
    result = json.loads(out.read_text())
    assert [t["seed"] for t in result["trials"]] == [5, 6]
    for t in result["trials"]:
        assert t["sim_s"] >= 2.9 and not t["success"]  # a 20-step policy does not pick
        assert set(t["stages"]) == {"pick", "press", "place"}
    s = result["summary"]
    assert s["trials"] == 2 and s["total"]["success"] == 0 and s["total"]["ci95"][1] > 0.6
    assert sum(s["escalation_vs_truth"].values()) == 2
    md = tmp_path / "RESULTS.md"
    proc = subprocess.run(
        [sys.executable, "-m", "trainer", "table", "--evals", str(out.parent), "--out", str(md)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    text = md.read_text()
    assert text.count("| FTACT (tiny) | trained | 2 |") == 2
    assert "python -m trainer eval --checkpoint" in text
