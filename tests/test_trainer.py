"""`trainer train`: tiny FTACT training on converter output, resume, refusals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from recorder.convert import ConvertOptions, convert
from tests import synthetic_episode as syn
from tests.conftest import ROOT, output_after_stop
from trainer.report import training_record
from trainer.train import StepClock, TrainError, torch_facts, use_amp


def _train(*args: str) -> subprocess.CompletedProcess:
    return _trainer("train", *args)


def _trainer(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "trainer", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def ftact_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("trainer")
    srcs = [syn.write_episode(root / f"ep{i}.mcap", 2.0, seed=i) for i in range(2)]
    srcs.append(syn.write_episode(root / "gave-up.mcap", 2.0, seed=2, outcome="failure"))
    out = root / "ds"
    convert(srcs, ConvertOptions(out=out, image_size=(32, 32), progress=False))
    return out


@pytest.mark.timeout(600)  # 150-290 s on CI's two workers: the default 300 s is for hangs
def test_tiny_ftact_trains_resumes_and_plots(ftact_dataset, tmp_path):
    out = tmp_path / "run"
    proc = _train(
        "--dataset", str(ftact_dataset), "--variant", "ftact", "--preset", "tiny", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    model = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "act" and config["chunk_size"] == 10
    assert config["input_features"]["observation.state"]["shape"] == [16]
    assert config["pretrained_backbone_weights"] is None
    assert (model / "model.safetensors").stat().st_size > 10_000
    rows = (out / "loss.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [5, 10, 15, 20]
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    run = json.loads((out / "pnr_train.json").read_text())
    assert run["variant"] == "ftact"
    assert run["amp"] == config["use_amp"] == use_amp("auto", "cpu")  # as lerobot was told
    assert run["step"] == 20 and run["invocations"] == 1 and run["finished"]
    assert run["episodes"] == 3 and run["frames"] > 0 and run["wall_s"] > run["train_s"] > 0
    assert run["failed_episodes_left_out"] == 1  # the failed demonstration is not imitated
    lerobot_cfg = json.loads((model / "train_config.json").read_text())
    assert lerobot_cfg["dataset"]["episodes"] == [0, 1]
    assert run["scenarios"] == {"trained": [0, 1, 2]}  # every scene in the data (seed checks)

    # as if the run had gone on past its checkpoint at 20 and been killed at 25
    with open(out / "loss.csv", "a") as f:
        f.write("25,9.9\n")
    (out / "pnr_train.json").write_text(json.dumps({**run, "step": 25}))
    proc = _train(
        "--dataset",
        str(ftact_dataset),
        "--variant",
        "ftact",
        "--preset",
        "tiny",
        "--out",
        str(out),
        "--resume",
        "--steps",
        "30",
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = (out / "loss.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [5, 10, 15, 20, 25, 30]  # 25 retrained
    assert "9.9" not in {r.split(",")[1] for r in rows}
    assert (out / "checkpoints" / "000030" / "pretrained_model" / "model.safetensors").is_file()
    again = json.loads((out / "pnr_train.json").read_text())  # summed over both runs
    assert again["step"] == 30 and again["invocations"] == 2 and again["wall_s"] > run["wall_s"]
    assert again["train_s"] > run["train_s"]
    assert again["init_from"] is None
    # an older checkpoint knows its own training time: loss.csv keeps it row by row
    older = training_record(str(out / "checkpoints" / "000020" / "pretrained_model"))
    assert older["step"] == 20 and older["train_s"] == run["train_s"] > 0


@pytest.mark.timeout(600)
def test_a_warm_start_learns_on_from_a_shipped_model(ftact_dataset, tmp_path):
    """The campaign goes on across machines that lose runs/: each one starts from the model
    the repository ships, on scenes the parent never saw, and the record adds them up."""
    from safetensors.torch import load_file

    from trainer.export import export_checkpoint

    parent_run = tmp_path / "parent"
    proc = _train("--dataset", str(ftact_dataset), "--variant", "ftact", "--preset", "tiny",
                  "--out", str(parent_run), "--steps", "10")  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    shipped = tmp_path / "models" / "ftact"
    export_checkpoint(parent_run / "checkpoints" / "last" / "pretrained_model", shipped)

    root = tmp_path / "new_scenes"
    root.mkdir()
    srcs = [syn.write_episode(root / f"ep{i}.mcap", 2.0, seed=i) for i in (7, 8)]
    new_ds = root / "ds"
    convert(srcs, ConvertOptions(out=new_ds, image_size=(32, 32), progress=False))
    child_run = tmp_path / "child"
    args = ["--dataset", str(new_ds), "--variant", "ftact", "--preset", "tiny",
            "--out", str(child_run), "--steps", "10", "--init-from", str(shipped)]  # fmt: skip
    proc = _train(*args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    child = json.loads((child_run / "pnr_train.json").read_text())
    assert child["step"] == 10
    assert child["init_from"]["step"] == 10 and child["init_from"]["train_s"] > 0
    assert child["scenarios"] == {"trained": [0, 1, 2, 7, 8]}  # the parent's scenes and its own
    # it learnt on from the parent's weights: 10 small steps away from them, where a
    # fresh start (another random draw) would be as far as the weights are large
    model = "checkpoints/last/pretrained_model/model.safetensors"
    w0 = load_file(parent_run / model)
    w1 = load_file(child_run / model)
    moved = [(w1[k] - w0[k]).norm() / w0[k].norm() for k in w0 if w0[k].dim() > 1]
    assert max(moved) < 0.1, max(moved)

    # a resume keeps its parentage; a parent of another shape is refused with a reason
    proc = _train(*args[:-2], "--resume", "--steps", "15")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert json.loads((child_run / "pnr_train.json").read_text())["init_from"] == child["init_from"]
    act_ds = tmp_path / "act"
    relayout = [sys.executable, "-m", "recorder", "relayout", str(new_ds), "--out", str(act_ds),
                "--layout", "act"]  # fmt: skip
    subprocess.run(relayout, cwd=ROOT, check=True, capture_output=True)
    proc = _train("--dataset", str(act_ds), "--variant", "act", "--preset", "tiny",
                  "--out", str(tmp_path / "wrong"), "--init-from", str(shipped))  # fmt: skip
    assert proc.returncode == 2 and "observation.state" in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "wrong").exists()

    # the child ships in its parent's place with the chain's curve: the parent's rows, then
    # its own moved on by the parent's 10 steps (the next link's export goes on from it)
    export_checkpoint(child_run / "checkpoints" / "last" / "pretrained_model", shipped, True)
    rows = [r.split(",") for r in (shipped / "chain_loss.csv").read_text().splitlines()[1:]]
    steps = [(int(s), int(link)) for s, _, link in rows]
    assert steps == [(5, 1), (10, 1), (15, 2), (20, 2), (25, 2)]
    assert (shipped / "chain_loss.png").read_bytes()[:4] == b"\x89PNG"
    png = tmp_path / "chain.png"
    proc = _trainer("chain", str(shipped), "--out", str(png))
    assert proc.returncode == 0 and png.read_bytes()[:4] == b"\x89PNG", proc.stderr[-2000:]
    proc = _trainer("chain", str(parent_run), "--out", str(png))  # a run, not an export
    assert proc.returncode == 2 and "chain_loss.csv" in proc.stderr

    # on the same disk the child trains on and ships again over its own earlier export:
    # the parent's rows are still the chain's first link, not lost with the folder's record
    proc = _train(*args[:-2], "--resume", "--steps", "20")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    export_checkpoint(child_run / "checkpoints" / "last" / "pretrained_model", shipped, True)
    rows = [r.split(",") for r in (shipped / "chain_loss.csv").read_text().splitlines()[1:]]
    assert [(int(s), int(link)) for s, _, link in rows] == [*steps, (30, 2)]


def test_sigterm_stops_lerobot_train_too(ftact_dataset, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "trainer", "train", "--dataset", str(ftact_dataset),
         "--variant", "ftact", "--preset", "tiny", "--out", str(out), "--steps", "100000"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},  # a crash on the way out says where
        # started with SIGTERM blocked, as from a thread that blocked it: exec keeps the
        # mask, and the trainer must unblock it (CI, 2026-12-21: a SIGTERM left pending)
        preexec_fn=lambda: signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM}),
    )  # fmt: skip
    deadline = time.monotonic() + 240
    while not (out / "loss.csv").is_file():  # lerobot is training
        assert time.monotonic() < deadline and proc.poll() is None, output_after_stop(proc)[-2000:]
        time.sleep(0.5)
    # the supervising parent asks torch in a child (torch_facts): torch beside OpenCV in one
    # process can crash at exit, which turned this exit 130 into SIGSEGV in CI
    maps = Path(f"/proc/{proc.pid}/maps").read_text()
    assert "libtorch" not in maps, "the trainer parent loaded torch"
    children = psutil.Process(proc.pid).children(recursive=True)
    assert any("lerobot_train" in " ".join(c.cmdline()) for c in children)
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(60)
    except subprocess.TimeoutExpired:  # (CI, 2026-12-21, training beside it): say where
        where = [f"{c.pid} {c.status()} {' '.join(c.cmdline())[:80]}"
                 for c in psutil.Process(proc.pid).children(recursive=True)]  # fmt: skip
        masks = [ln for ln in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                 if ln.startswith(("SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt"))]  # fmt: skip
        where.append("; ".join(masks))
        proc.send_signal(signal.SIGABRT)  # PYTHONFAULTHANDLER: its threads' stacks, then gone
        pytest.fail(f"no exit 60 s after SIGTERM; below it: {where}; output: "
                    f"{output_after_stop(proc)[-3000:]}")  # fmt: skip
    output = proc.stdout.read()
    assert rc == 130, f"exit {rc}:\n{output[-4000:]}"
    assert "resume from the last checkpoint" in output
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, [c.cmdline() for c in alive]


def test_refuses_what_cannot_be_right(ftact_dataset, tmp_path):
    proc = _train(
        "--dataset",
        str(ftact_dataset),
        "--variant",
        "act",
        "--preset",
        "tiny",
        "--out",
        str(tmp_path / "a"),
    )
    assert proc.returncode == 2 and "layout 'ftact'" in proc.stderr
    proc = _train(
        "--dataset",
        str(ftact_dataset),
        "--variant",
        "ftact",
        "--preset",
        "tiny",
        "--out",
        str(tmp_path / "b"),
        "--imagenet",
    )
    assert proc.returncode == 2 and "never downloads" in proc.stderr
    proc = _train(
        "--dataset",
        str(ftact_dataset),
        "--variant",
        "ftact",
        "--preset",
        "huge",
        "--out",
        str(tmp_path / "c"),
    )
    assert proc.returncode == 2 and "preset must be one of" in proc.stderr
    proc = _train(
        "--dataset", str(ftact_dataset), "--variant", "ftact", "--preset", "tiny",
        "--out", str(tmp_path / "d"), "--amp", "maybe",
    )  # fmt: skip
    assert proc.returncode == 2 and "amp must be auto, on or off" in proc.stderr
    assert not any((tmp_path / name).exists() for name in "abd")


def test_a_torch_that_cannot_load_is_a_clear_error(tmp_path, monkeypatch):
    (tmp_path / "torch.py").write_text("raise ImportError('a broken torch install')\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))  # the probe's child imports this one
    torch_facts.cache_clear()
    try:
        with pytest.raises(TrainError, match="(?s)torch cannot be loaded here.*a broken torch"):
            torch_facts()
    finally:
        torch_facts.cache_clear()


def test_step_clock_counts_past_lerobots_rounded_steps():
    clock = StepClock(900, 50)  # resumed at 900, one log line every 50 steps
    printed = ["950", *["1K"] * 10, "2K"]  # 1000..1450 print as 1K, 1500 as 2K
    assert [clock.next(p) for p in printed] == list(range(950, 1501, 50))
