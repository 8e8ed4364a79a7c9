"""`trainer flywheel`: a round of recoveries through the real stack, the operator's
intervention into the data, a fine-tune and an evaluation; resumed, nothing redone."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT
from trainer.train import dataset_size


@pytest.mark.timeout(1200)
def test_one_flywheel_round_turns_an_escalation_into_data_and_a_new_policy(checkpoint, tmp_path):  # noqa: E501
    base_ds = checkpoint.parents[3] / "ds"
    out = tmp_path / "fw"
    args = [
        sys.executable, "-m", "trainer", "flywheel", "--checkpoint", str(checkpoint),
        "--dataset", str(base_ds), "--out", str(out), "--rounds", "1", "--recoveries", "1",
        "--finetune-steps", "5", "--eval-trials", "1", "--max-sim-s", "2", "--workers", "1",
    ]  # fmt: skip
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (rec,) = [json.loads(line) for line in (out / "rounds.jsonl").read_text().splitlines()]
    assert rec["handover"]["k"] == 1 and rec["handover"]["n"] == 1  # a tiny policy fails
    assert rec["escalation_stages"]["pick"] == 1 and rec["resolved_by_operator"] == 1
    assert rec["interventions"] == 1 and rec["added"]["episodes"] == 1
    # sim truth at the recovery's end agrees with the operator's "finished": it stands
    (row,) = [json.loads(line) for line in (out / "round_0" / "recoveries.jsonl").open()]
    assert row["truth"]["standing"] and row["truth"]["tilt_deg"] <= 10, row["truth"]
    assert rec["truth_standing"] == 1
    assert rec["added"]["frames"] > 100
    assert rec["trained"]["to_step"] == rec["trained"]["from_step"] + 5
    assert rec["eval_after"]["trials"] == 1 and rec["eval_before"] is not None
    assert (out / "flywheel.png").stat().st_size > 5000
    # the base dataset is untouched; the flywheel's copy has the operator's episode, marked
    assert dataset_size(out / "dataset")["episodes"] == dataset_size(base_ds)["episodes"] + 1
    added = json.loads(
        (out / "dataset" / "meta" / "pnr_episodes.jsonl").read_text().splitlines()[-1]
    )
    assert added["source_kind"] == "intervention" and added["scenario_seed"] == 2_000_000
    run = json.loads((out / "run" / "pnr_train.json").read_text())
    assert 2_000_000 in run["scenarios"]["trained"]  # its training scenes, for seed checks
    assert "| 0 | 1/1, 100% [" in proc.stdout
    # RESULTS.md's section: the rounds and the plot, linked from the document's folder
    doc = tmp_path / "docs" / "RESULTS.md"
    table = subprocess.run(
        [sys.executable, "-m", "trainer", "table", "--evals", str(tmp_path / "none"),
         "--out", str(doc), "--flywheel", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert table.returncode == 0, table.stderr[-2000:]
    text = doc.read_text()
    assert "## The handover flywheel" in text and "| 0 | 1/1, 100% [" in text
    assert "![The flywheel's rounds](../fw/flywheel.png)" in text

    again = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert len((out / "rounds.jsonl").read_text().splitlines()) == 1  # resumed: nothing redone
    assert "recoveries with policy" not in again.stdout


@pytest.mark.timeout(600)
def test_a_fine_tune_killed_midway_goes_on_to_its_planned_step(checkpoint, tmp_path):
    from trainer.flywheel import FlywheelRequest, finetune, prepare
    from trainer.train import TrainRequest, last_step, train

    req = FlywheelRequest(checkpoint, checkpoint.parents[3] / "ds", tmp_path, finetune_steps=6)
    ds, run = prepare(req)
    start = last_step(run)
    # each half ends on a multiple of the tiny preset's log_freq (5), so each logs a loss
    # line with lerobot's step time, which is what train_s sums
    mid = (start // 5 + 1) * 5
    plan = tmp_path / "round_0" / "finetune.json"
    plan.parent.mkdir()
    train_s = lambda: json.loads((run / "pnr_train.json").read_text()).get("train_s", 0.0)  # noqa: E731
    before = train_s()
    plan.write_text(json.dumps({"from_step": start, "to_step": mid + 5, "train_s_before": before}))
    # what a kill leaves: the plan written, a checkpoint halfway there
    train(TrainRequest(dataset=ds, variant="ftact", preset="tiny", out=run, resume=True,
                       steps=mid), echo=lambda _: None)  # fmt: skip
    assert last_step(run) == mid
    halfway = train_s() - before
    done = finetune(req, ds, run, plan, echo=lambda _: None)
    assert done["from_step"] == start and done["to_step"] == mid + 5 == last_step(run)
    assert done["train_s"] > halfway > 0  # both parts of the fine-tune, lerobot's step times


@pytest.mark.timeout(600)
def test_a_flywheel_can_start_from_an_exported_model(checkpoint, tmp_path):
    """models/ftact has weights but no optimizer: round 0's fine-tune starts a run from it
    (its scenes and steps kept as the parent's), and from then on the run is the policy."""
    from trainer.export import export_checkpoint
    from trainer.flywheel import FlywheelError, FlywheelRequest, finetune, policy_of, prepare
    from trainer.train import last_step

    exported = tmp_path / "models" / "ftact"
    export_checkpoint(checkpoint, exported)
    req = FlywheelRequest(exported, checkpoint.parents[3] / "ds", tmp_path / "fw", finetune_steps=3)
    ds, run = prepare(req)
    assert not run.exists() and policy_of(req, run) == exported  # policy 0 is the export
    plan = tmp_path / "fw" / "round_0" / "finetune.json"
    done = finetune(req, ds, run, plan, echo=lambda _: None)
    assert done["from_step"] == 0 and done["to_step"] == 3 == last_step(run)
    assert policy_of(req, run) == run / "checkpoints" / "last" / "pretrained_model"
    rec = json.loads((run / "pnr_train.json").read_text())
    assert rec["init_from"]["checkpoint"] == str(exported.resolve())
    parent = json.loads((exported / "pnr_train.json").read_text())
    assert rec["init_from"]["step"] == parent["step"]

    with pytest.raises(FlywheelError, match="neither in a `trainer train` run nor an exported"):
        prepare(FlywheelRequest(tmp_path / "nothing", ds, tmp_path / "fw2"))
