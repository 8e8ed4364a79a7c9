"""`trainer eval` / `table`: lockstep trials through the policy server, judged by sim truth."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.conftest import ROOT, output_after_stop
from trainer.evaluate import summarize
from trainer.journal import JournalError, TrialJournal, journal_path
from trainer.report import paired, results_markdown
from trainer.seeds import training_overlap
from trainer.stats import mcnemar_exact, wilson


def test_wilson_and_mcnemar():
    lo, hi = wilson(5, 5)
    assert hi == 1.0 and lo == pytest.approx(0.566, abs=1e-3)  # the paper's 5/5 is not 100%
    lo, hi = wilson(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0714, abs=1e-3)
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)
    assert mcnemar_exact(3, 3) == 1.0


def test_eval_compare_and_table(checkpoint, tmp_path):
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
            "--workers",
            "2",
            "--wrench",  # the checkpoint's closed-loop ablation; --compare reads the live one
            "mean",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "| Pick | Press | Place | Total |" in proc.stdout and "McNemar p" in proc.stdout
    assert "| standing at the end | 0% | 0% |" in proc.stdout  # paired on where it ended
    result = json.loads(out.read_text())
    assert [t["seed"] for t in result["trials"]] == [5, 6]  # seed order, whichever robot
    assert {t["robot"] for t in result["trials"]} == {"ghost-01-w1", "ghost-01-w2"}
    assert result["workers"] == 2
    assert result["wrench_input"] == "mean"
    live = json.loads(out.with_name("tiny_compare.json").read_text())
    assert live["wrench_input"] == "live" and [t["seed"] for t in live["trials"]] == [5, 6]
    logs = "".join(f.read_text() for f in (out.parent / "eval_logs").glob("policy_server*"))
    assert logs.count("reads its training data's mean wrench") == 1, logs[-2000:]
    for t in result["trials"]:
        assert t["sim_s"] >= 2.9 and not t["success"]  # a 20-step policy does not pick
        assert set(t["stages"]) == {"pick", "press", "place"}
        assert t["end"]["tilt_deg"] > 45 and not t["end"]["standing"]  # still lying
    s = result["summary"]
    assert s["trials"] == 2 and s["total"]["success"] == 0 and s["total"]["ci95"][1] > 0.6
    assert s["ended_standing"]["success"] == 0 and s["ended_standing"]["ci95"][1] > 0.6
    assert s["quiet_and_not_standing"] == 2  # the 20-step policy's trials end quietly
    assert sum(s["escalation_vs_truth"].values()) == 2
    assert s["pick_failures"]["trials"] == 2 and 0 < s["pick_failures"]["closest_m_median"] < 2
    assert "Without a Pick (2): the tool came within" in proc.stdout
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
    assert text.count("| FTACT (tiny) | trained | 2 |") == 1
    five = " | ".join(["0% [0-66]"] * 5)  # Pick, Press, Place, Total, standing at the end
    assert text.count(f"| FTACT (tiny) | trained | 2 | {five} |") == 1
    assert text.count("| FTACT (tiny, mean wrench) | trained | 2 |") == 1
    assert "![Table I](results_table.png)" in text
    assert (tmp_path / "results_table.png").stat().st_size > 5000  # a drawn chart
    assert result["training"]["variant"] == "ftact" and result["training"]["step"] > 0
    policies = text.split("## Policies")[1]  # one row per checkpoint: data, steps, time
    assert (
        policies.count("| FTACT (tiny) |") == 1 and f"| {result['training']['step']} |" in policies
    )
    assert (
        "python -m trainer eval --checkpoint" in text
        and "--seed 5 --workers 2`: seeds 5..6" in text
    )


def _eval_args(ckpt, out, *extra: str) -> list[str]:
    return [sys.executable, "-m", "trainer", "eval", "--checkpoint", str(ckpt),
            "--out", str(out), *extra]  # fmt: skip


def test_a_policy_that_stops_itself_fails_its_trial(checkpoint, tmp_path):
    out = tmp_path / "evals" / "stopped.json"
    env = {**os.environ, "PNR_POLICY_MAX_JUMP_RAD": "1e-6"}  # every chunk is invalid
    proc = subprocess.run(
        _eval_args(checkpoint, out, "--trials", "1", "--max-sim-s", "40"),
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (trial,) = json.loads(out.read_text())["trials"]
    assert trial["failure"].startswith("policy stopped: 3 invalid chunks in a row")
    assert trial["sim_s"] < 5 and not trial["success"]  # not 40 s of robot waiting


def _stack_after_first_trial(proc: subprocess.Popen, journal) -> list[psutil.Process]:
    """Wait until the evaluation has journalled a judged trial; its stack's processes."""
    deadline = time.monotonic() + 240
    while not (journal.is_file() and len(journal.read_text().splitlines()) >= 2):
        assert time.monotonic() < deadline and proc.poll() is None, output_after_stop(proc)
        time.sleep(0.2)
    return psutil.Process(proc.pid).children(recursive=True)


def test_sigterm_stops_the_eval_and_its_stack_and_resume_keeps_its_trials(checkpoint, tmp_path):  # noqa: E501
    out = tmp_path / "evals" / "cut.json"
    journal = journal_path(out)
    args = _eval_args(checkpoint, out, "--max-sim-s", "2", "--workers", "2", "--seed", "100")
    proc = subprocess.Popen(
        [*args, "--trials", "50"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    children = _stack_after_first_trial(proc, journal)
    assert len(children) >= 4  # router, two sim robots, policy server
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 130
    assert "--resume" in proc.stdout.read()
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, [p.cmdline() for p in alive]
    assert not out.exists()
    kept = {
        json.loads(line)["seed"]: json.loads(line) for line in journal.read_text().splitlines()[1:]
    }
    assert kept and len(kept) < 50

    again = subprocess.run([*args, "--trials", "50"], cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 2 and "pass --resume" in again.stderr  # not silently redone
    n = max(kept) - 100 + 2  # at least one trial still to run
    resumed = subprocess.run(
        [*args, "--trials", str(n), "--resume"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert f"{len(kept)} of {n} trials kept" in resumed.stdout
    result = json.loads(out.read_text())
    assert [t["seed"] for t in result["trials"]] == list(range(100, 100 + n))
    assert result["trials_resumed"] == len(kept) and result["summary"]["trials"] == n
    for t in result["trials"]:
        if t["seed"] in kept:
            assert t == kept[t["seed"]]  # the judged trial itself, not a rerun
    assert not journal.exists()


def test_a_stack_part_that_dies_ends_the_eval_promptly_and_keeps_its_trials(checkpoint, tmp_path):  # noqa: E501
    out = tmp_path / "evals" / "died.json"
    journal = journal_path(out)
    args = _eval_args(checkpoint, out, "--max-sim-s", "2", "--workers", "2", "--trials", "50")
    proc = subprocess.Popen(
        args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    children = _stack_after_first_trial(proc, journal)
    (server,) = [c for c in children if "services.policy_server" in c.cmdline()]
    server.kill()
    killed = time.monotonic()
    assert proc.wait(90) == 1  # both robots' trials end: no thread left waiting
    assert time.monotonic() - killed < 60
    text = proc.stdout.read()
    assert "trainer eval: a trial failed" in text and "--resume" in text, text[-2000:]
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, [p.cmdline() for p in alive]
    assert not out.exists() and len(journal.read_text().splitlines()) >= 2


@pytest.mark.timeout(900)
def test_eval_from_a_stage_hands_the_robot_over_and_judges_the_rest(checkpoint, tmp_path):  # noqa: E501
    out = tmp_path / "evals" / "from.json"
    proc = subprocess.run(
        _eval_args(checkpoint, out, "--trials", "2", "--max-sim-s", "3", "--from-stage",
                   "press", "--compare", str(checkpoint)),
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["from_stage"] == "press" and result["variation"] == "store"
    assert [t["seed"] for t in result["trials"]] == [1_000_000, 1_000_001]  # evaluation block
    for t in result["trials"]:
        assert not t.get("operator_failed"), t  # the operator picked, then let go
        assert t["stages"]["pick"] == 0.0 and t["stages"]["press"] is None  # tiny: no press
        assert t["from_stage"] == "press" and t["failure"] and not t["success"]
        assert t["first_hold_s"] == 0.0  # the bottle was in the hand when the policy got it
    assert result["summary"]["operator_failed"] == 0
    assert "| operator |" in proc.stdout and "McNemar p" in proc.stdout
    twin = json.loads(out.with_name("from_compare.json").read_text())
    assert [t["stages"] for t in twin["trials"]] == [t["stages"] for t in result["trials"]]
    md = tmp_path / "RESULTS.md"
    subprocess.run(
        [sys.executable, "-m", "trainer", "table", "--evals", str(out.parent), "--out", str(md)],
        cwd=ROOT, check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    text = md.read_text()
    assert "## From Press: the operator hands over, the policy finishes" in text
    assert "--from-stage press" in text and "No full evaluations stored yet." in text

    place = tmp_path / "evals" / "place.json"
    proc = subprocess.run(
        _eval_args(checkpoint, place, "--trials", "1", "--max-sim-s", "2", "--from-stage",
                   "place", "--seed", "1000007"),
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (t,) = json.loads(place.read_text())["trials"]
    assert t["stages"]["pick"] == 0.0 and t["stages"]["press"] == 0.0, t  # by the operator
    assert t["stages"]["place"] is None and not t.get("operator_failed")


def test_eval_refuses_seeds_the_checkpoint_was_trained_on(checkpoint, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(checkpoint, run / "checkpoints" / "last" / "pretrained_model")
    rec = json.loads((checkpoint.parents[2] / "pnr_train.json").read_text())
    rec["scenarios"] = {"trained": [3, 4, 1_000_001]}
    (run / "pnr_train.json").write_text(json.dumps(rec))
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "e.json"
    proc = subprocess.run(
        _eval_args(ckpt, out, "--trials", "5"), cwd=ROOT, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and not out.exists()
    assert "1 of the 5 evaluation seeds (trained 1000001..1000001)" in proc.stderr
    assert "--allow-training-seeds" in proc.stderr
    untrained = subprocess.run(
        _eval_args(ckpt, out, "--trials", "1", "--seed", "3", "--split", "untrained",
                   "--max-sim-s", "1"),
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert untrained.returncode == 0, untrained.stderr[-2000:]  # seed 3 of the other split
    assert json.loads(out.read_text())["trials"][0]["seed"] == 3
    assert training_overlap({}, "trained", range(3)) is None  # no record: cannot tell
    assert training_overlap(rec, "trained", range(5)) == [3, 4]


def test_journal_keeps_whole_lines_under_the_same_conditions(tmp_path):
    path = tmp_path / "e.json.partial.jsonl"
    cond = {"checkpoint": "/c", "split": "trained", "max_sim_s": 45.0}
    j = TrialJournal(path, cond)
    assert j.open(resume=False) == {}
    j.add({"seed": 3, "success": True})
    j.close()
    with path.open("a") as f:
        f.write('{"seed": 4, "succ')  # killed mid-write
    with pytest.raises(JournalError, match="holds 1 finished trials"):
        TrialJournal(path, cond).open(resume=False)
    with pytest.raises(JournalError, match="not {"):
        TrialJournal(path, {**cond, "split": "untrained"}).open(resume=True)
    j = TrialJournal(path, cond)
    assert j.open(resume=True) == {3: {"seed": 3, "success": True}}
    j.add({"seed": 5, "success": False})
    j.finish()
    assert not path.exists()
    path.write_text("not json\n")
    with pytest.raises(JournalError, match="not a trial journal"):
        TrialJournal(path, cond).open(resume=True)


def test_probe_swaps_inputs_per_stage(checkpoint, tmp_path):
    dataset = checkpoint.parents[3] / "ds"  # the fixture's synthetic episodes (no truth)
    out = tmp_path / "probe.json"
    proc = subprocess.run(
        [sys.executable, "-m", "trainer", "probe", "--checkpoint", str(checkpoint),
         "--dataset", str(dataset), "--episodes", "2", "--every", "10", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "| stage (detected) | frames | policy L1 |" in proc.stdout
    result = json.loads(out.read_text())
    assert result["labels"] == "detected" and result["episodes"] == [0, 1]
    assert sum(s["frames"] for s in result["stages"].values()) >= 10
    for s in result["stages"].values():  # an FTACT checkpoint: the wrench was swapped too
        assert min(s["policy_l1"], s["other_images_l1"], s["other_wrench_l1"]) >= 0
    assert "median first-action jump" in proc.stdout  # and its force swept
    assert set(result["force_sweep"]) == set(result["stages"])
    for s in result["force_sweep"].values():
        assert s["forces_n"] == [0.0, 22.0, 45.0, 90.0, 150.0]
        assert all(j >= 0 for j in s["jump_rad_median"])
        assert all(0 <= o <= 1 for o in s["over_limit"])


def test_probe_refuses_forces_that_are_not_newtons(checkpoint):
    dataset = checkpoint.parents[3] / "ds"
    proc = subprocess.run(
        [sys.executable, "-m", "trainer", "probe", "--checkpoint", str(checkpoint),
         "--dataset", str(dataset), "--forces", "0,lots"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
        env={**os.environ, "COLUMNS": "200"},  # the error box unwrapped
    )  # fmt: skip
    assert proc.returncode == 2 and "newtons, comma-separated" in proc.stderr


def test_probe_without_forces_sweeps_nothing(checkpoint):
    from trainer.probe import ProbeRequest, probe, sweep_table

    dataset = checkpoint.parents[3] / "ds"
    result = probe(ProbeRequest(checkpoint, dataset, episodes=1, every=20, forces=()))
    assert result["stages"] and result["force_sweep"] == {} and sweep_table(result) == ""


def test_force_sweep_sets_the_force_and_measures_the_chunk_checks_jump():
    from services.policy_server.chunks import first_action_jump
    from services.policy_server.settings import PolicyServerSettings
    from trainer.probe import ProbeRequest, with_force

    state = np.zeros(16, np.float32)
    state[:10] = 0.1
    state[10:13] = [3.0, 0.0, 4.0]  # 5 N
    st = with_force(state, 50.0)
    assert np.allclose(st[10:13], [30.0, 0.0, 40.0]) and np.array_equal(st[:10], state[:10])
    assert np.array_equal(st[13:], state[13:]) and state[10] == 3.0  # a copy
    quiet = state.copy()
    quiet[10:13] = [0.2, 0.0, 0.0]  # no direction to keep: up
    assert np.allclose(with_force(quiet, 7.0)[10:13], [0.0, 0.0, 7.0])
    chunk = np.full((5, 10), 0.1)
    chunk[0, 2] = 0.8  # arm_2 jumps 0.7 rad
    chunk[0, 9] = 5.0  # a finger is not the check's business
    chunk[1, 3] = 9.0  # nor a later action
    assert first_action_jump(chunk, state[:10]) == pytest.approx(0.7)
    shipped = PolicyServerSettings.model_fields["max_jump_rad"].default
    assert ProbeRequest(Path("c"), Path("d")).max_jump == shipped  # the server's limit


def _ev(variant: str, split: str, seeds: list[int], wins: list[bool]) -> dict:
    trials = [
        {"seed": s, "success": w, "stages": {"pick": 1.0, "press": 2.0 if w else None,
                                             "place": 3.0 if w else None},
         "escalated": not w}
        for s, w in zip(seeds, wins, strict=True)
    ]  # fmt: skip
    training = {"variant": variant, "preset": "small", "dataset": "/d", "layout": variant,
                "image_size": [96, 128], "episodes": 104, "frames": 86961, "step": 10000,
                "wall_s": 12600.0, "device": "cpu", "amp": True}  # fmt: skip
    return {"checkpoint": f"/runs/{variant}", "training": training, "split": split,
            "seed": seeds[0], "max_sim_s": 45.0, "summary": summarize(trials),
            "trials": trials}  # fmt: skip


def test_results_pair_ftact_with_act_on_the_same_seeds():
    evals = [
        _ev("ftact", "trained", [0, 1, 2, 3], [True, True, True, False]),
        _ev("act", "trained", [0, 1, 2, 3], [True, False, False, False]),
        _ev("act", "untrained", [0, 1, 2, 3], [False] * 4),
        _ev("ftact", "untrained", [7, 8, 9, 10], [True] * 4),  # other seeds: not paired
    ]
    assert [(a["split"], b["split"]) for a, b in paired(evals)] == [("trained", "trained")]
    text = results_markdown(evals, None, "## Why\n\nBecause.")
    assert "## FTACT against ACT on the same seeds" in text and "## Why" in text
    assert "| total | 75% | 25% | +50 pts | 2 | 0 | 0.500 |" in text
    policies = text.split("## Policies")[1].split("##")[0]
    assert policies.count("| FTACT (small) |") == 1 and policies.count("| ACT (small) |") == 1
    assert "| 104 / 86961 | 10000 | 3.5 h | cpu (bf16 autocast) |" in policies


def test_a_chain_links_policy_row_counts_the_whole_chain():
    ev = _ev("ftact", "trained", [0, 1], [True, False])
    ev["training"].update(step=4500, train_s=23252.2, init_from={"step": 200, "train_s": 6036.6})
    policies = results_markdown([ev], None).split("## Policies")[1].split("##")[0]
    assert "| 4500 (4700 in the chain) | 6.5 h / 3.5 h; 8.1 h in the chain |" in policies


def test_an_averaged_policy_is_named_and_its_steps_listed():
    ev = _ev("ftact", "trained", [0, 1], [True, False])
    ev["training"]["averaged"] = {"steps": [600, 1000], "checkpoints": ["a", "b"]}
    text = results_markdown([ev], None)
    assert "| FTACT (small, averaged) | trained |" in text
    policies = text.split("## Policies")[1].split("##")[0]
    assert "| 10000; weights averaged over steps 600, 1000 |" in policies
