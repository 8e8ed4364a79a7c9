"""Recorded scripted episodes -> datasets -> stock lerobot-train; stage labels vs truth."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from recorder.align import align, load_episode
from recorder.labels import label_episode
from tests.conftest import ROOT

OFFLINE = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=OFFLINE,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("episodes")
    _run("-m", "recorder", "collect", "--episodes", "2", "--out", str(out), "--seed", "7")
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 2
    return files


@pytest.fixture(scope="module")
def datasets(episodes, tmp_path_factory) -> dict[str, Path]:
    """The ftact dataset converted, the other layouts derived from it with `recorder
    relayout`, as the campaign makes them (test_convert checks that relayout gives what
    a conversion gives), so stock lerobot-train is tried on what we train on."""
    root = tmp_path_factory.mktemp("datasets")
    out = {layout: root / layout for layout in ("ftact", "act", "ftact_env")}
    _run("-m", "recorder", "convert", *map(str, episodes), "--out", str(out["ftact"]),
         "--layout", "ftact", "--image-size", "48x64", "--no-progress")  # fmt: skip
    for layout in ("act", "ftact_env"):
        _run("-m", "recorder", "relayout", str(out["ftact"]), "--out", str(out[layout]),
             "--layout", layout)  # fmt: skip
    return out


def test_detector_labels_follow_sim_truth(episodes):
    for path in episodes:
        ep = load_episode(path)
        labels = label_episode(ep, align(ep))
        det, truth = labels.detected_times, labels.truth_times
        assert labels.detector_failure is None and labels.truth_failure is None
        assert all(det[s] is not None and truth[s] is not None for s in ("pick", "press", "place"))
        # Moments, not decision times (bench_stages: 97-100% of stages within 200 ms).
        for stage in ("pick", "press", "place"):
            assert abs(det[stage] - truth[stage]) < 0.3, (stage, labels.summary())
        assert labels.agreement > 0.8


def test_datasets_load_offline_with_both_observation_spaces(datasets, episodes):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shapes = {}
    for layout, root in datasets.items():
        ds = LeRobotDataset("local/pnr", root=root)
        assert ds.num_episodes == 2 and ds.fps == 50
        item = ds[len(ds) // 2]
        shapes[layout] = {k: tuple(v.shape) for k, v in item.items() if hasattr(v, "shape")}
        assert shapes[layout]["observation.images.head"] == (3, 48, 64)
        records = [
            json.loads(x) for x in (root / "meta/pnr_episodes.jsonl").read_text().splitlines()
        ]
        assert {r["source"] for r in records} == {str(p.resolve()) for p in episodes}
        assert all(r["operator"] == "scripted" and r["outcome"] for r in records)
        assert all(r["stages"]["agreement"] > 0.8 for r in records)
    assert shapes["ftact"]["observation.state"] == (16,)
    assert shapes["act"]["observation.state"] == (10,)
    assert shapes["ftact_env"]["observation.state"] == (10,)
    assert shapes["ftact_env"]["observation.environment_state"] == (6,)


@pytest.mark.parametrize("layout", ["ftact", "act"])
def test_stock_lerobot_train_runs_on_the_dataset(datasets, layout, tmp_path):
    out = tmp_path / "train"
    _run(
        "-m",
        "lerobot.scripts.lerobot_train",
        "--dataset.repo_id=local/pnr",
        f"--dataset.root={datasets[layout]}",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--wandb.enable=false",
        "--num_workers=0",
        "--steps=20",
        "--batch_size=2",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.chunk_size=10",
        "--policy.n_action_steps=10",
        "--save_freq=20",
        "--log_freq=10",
        f"--output_dir={out}",
    )
    model = out / "checkpoints" / "last" / "pretrained_model"
    names = {p.name for p in model.iterdir()}
    assert {"config.json", "model.safetensors"} <= names
    assert any("processor" in n for n in names)
    config = json.loads((model / "config.json").read_text())
    state = config["input_features"]["observation.state"]["shape"]
    assert state == [16 if layout == "ftact" else 10]


def test_plot_cli_writes_the_figure(episodes, tmp_path):
    png = tmp_path / "ft.png"
    _run("-m", "recorder", "plot", str(episodes[0]), "--out", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
