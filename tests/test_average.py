"""`trainer average`: one policy from a run's checkpoints, loaded as any checkpoint is."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from tests.test_policy_server import _random_observation
from tests.test_trainer import _trainer
from trainer.average import average_checkpoints
from trainer.chain import read_chain, read_loss
from trainer.report import training_record


def _run_with_two_checkpoints(checkpoint, tmp_path):
    """The fixture's run, copied, with an earlier checkpoint at step 10 whose floating
    weights are the last one's plus noise (its integer tensors changed as well)."""
    run = tmp_path / "run"
    shutil.copytree(checkpoint.parents[2], run, symlinks=False)
    last = run / "checkpoints" / "last"
    step = json.loads((last / "training_state" / "training_step.json").read_text())["step"]
    early = run / "checkpoints" / "000010"
    shutil.rmtree(early, ignore_errors=True)
    shutil.copytree(last, early)
    (early / "training_state" / "training_step.json").write_text(json.dumps({"step": 10}))
    weights = load_file(early / "pretrained_model" / "model.safetensors")
    g = torch.Generator().manual_seed(0)
    noisy = {
        k: (v + 0.05 * torch.randn(v.shape, generator=g) if v.is_floating_point() else v + 1)
        for k, v in weights.items()
    }
    save_file(noisy, early / "pretrained_model" / "model.safetensors")
    return run, early / "pretrained_model", last / "pretrained_model", step


def test_the_mean_of_two_checkpoints_loads_and_keeps_the_record(checkpoint, tmp_path):
    from services.policy_server.checkpoint import LoadedPolicy

    run, early, late, step = _run_with_two_checkpoints(checkpoint, tmp_path)
    out = tmp_path / "avg"
    proc = _trainer("average", str(late), str(early), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"averaged over steps [10, {step}]" in proc.stdout

    a, b = load_file(early / "model.safetensors"), load_file(late / "model.safetensors")
    mean = load_file(out / "model.safetensors")
    assert set(mean) == set(a)
    floats = [k for k, v in a.items() if v.is_floating_point()]
    assert floats
    for k, v in a.items():
        if v.is_floating_point():
            assert mean[k].dtype == b[k].dtype
            torch.testing.assert_close(mean[k], (v + b[k]) / 2, rtol=1e-6, atol=1e-6)
        else:
            assert torch.equal(mean[k], b[k])  # counters: the newest checkpoint's
    record = training_record(str(out))
    assert record["step"] == step  # the newest one's, its scenes (seed checks) with it
    assert record["scenarios"] == training_record(str(late))["scenarios"]
    assert record["averaged"]["steps"] == [10, step]
    assert (out / "loss.csv").is_file()
    # the chain's curve up to the newest checkpoint, for a run started from the mean
    own = [(s, loss, 1) for s, loss in read_loss(run) if s <= step]
    assert own and read_chain(out) == own

    # lerobot loads it as a checkpoint, and the policy is the mean, not either input
    pol, newest = LoadedPolicy(out, "cpu"), LoadedPolicy(late, "cpu")
    obs = _random_observation(np.random.default_rng(0), pol.cameras)
    chunk, _ = pol.infer(obs)
    assert chunk.shape == newest.infer(obs)[0].shape and np.isfinite(chunk).all()
    assert not np.allclose(chunk, newest.infer(obs)[0])

    # the same weights twice average to the same policy
    twin = run / "checkpoints" / "000015"
    shutil.copytree(late.parent, twin)
    (twin / "training_state" / "training_step.json").write_text(json.dumps({"step": 15}))
    same = tmp_path / "same"
    average_checkpoints([late, twin / "pretrained_model"], same)
    np.testing.assert_allclose(
        LoadedPolicy(same, "cpu").infer(obs)[0], newest.infer(obs)[0], rtol=0, atol=1e-5
    )


def test_average_refuses_what_is_not_one_run(checkpoint, tmp_path):
    run, early, late, _ = _run_with_two_checkpoints(checkpoint, tmp_path)
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints([late], tmp_path / "x")
    with pytest.raises(ValueError, match="not a lerobot pretrained_model"):
        average_checkpoints([late, tmp_path], tmp_path / "x")
    with pytest.raises(ValueError, match="exists"):
        average_checkpoints([late, early], run)

    other = tmp_path / "other"  # another run: its own record above it
    shutil.copytree(run, other)
    with pytest.raises(ValueError, match="of one run"):
        average_checkpoints([late, other / "checkpoints" / "000010" / "pretrained_model"],
                            tmp_path / "x")  # fmt: skip

    stats = next(early.glob("policy_preprocessor_*.safetensors"))  # other data statistics
    save_file({k: v + 1 for k, v in load_file(stats).items()}, stats)
    with pytest.raises(ValueError, match="not the same run"):
        average_checkpoints([late, early], tmp_path / "x")
    assert not (tmp_path / "x").exists()

    proc = _trainer("average", str(late), "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "at least two" in proc.stderr
