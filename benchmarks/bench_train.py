"""Training speed per preset on this machine: `trainer train` vs a bare lerobot loop.

    ./pnr py -m benchmarks.bench_train [--presets tiny small] [--steps 40] [--dataset DIR]

For each preset: a dataset at the preset's image size (synthetic episodes, or
--dataset), then (1) `trainer train` (stock lerobot-train underneath), steps/s from
the arrival times of its log lines after the first (start-up, dataset load and the
first batches excluded); (2) a bare loop in this process with lerobot's own parts on
the same data and config: LeRobotDataset with the action chunk's delta timestamps,
a shuffled DataLoader with the preset's workers and batch size, ACTPolicy, lerobot's
pre-processor, AdamW, forward/backward/clip/step. Ratio = (1) / (2). Then CPU
inference latency per chunk (preprocessor + predict_action_chunk + postprocessor) on
the checkpoint of (1), for each preset, and for `paper` (480x640, trained 1 step).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_policy import make_checkpoint, raw_predict, synthetic_dataset
from trainer.presets import PRESETS
from trainer.train import LOSS_LINE, TrainRequest, parse_step, train, use_amp


def dataset_for(work: Path, preset: str) -> Path:
    return synthetic_dataset(work, PRESETS[preset].image_size, 4, 10.0, name=f"ds_{preset}")


def trainer_rate(
    ds: Path, preset: str, steps: int, out: Path, log_every: int, amp: str
) -> tuple[float, Path]:
    """steps/s of `trainer train` between its first and last log line."""
    seen: list[tuple[int, float]] = []

    def echo(line: str) -> None:
        m = LOSS_LINE.search(line)
        if m:
            seen.append((parse_step(m.group(1)), time.monotonic()))

    ckpt = train(
        TrainRequest(
            dataset=ds,
            variant="ftact",
            out=out,
            preset=preset,
            steps=steps,
            log_freq=log_every,
            device="cpu",
            amp=amp,
        ),
        echo=echo,
    )
    if len(seen) < 2:
        raise SystemExit(f"too few log lines from lerobot-train: {seen}")
    (s0, t0), (s1, t1) = seen[0], seen[-1]
    return (s1 - s0) / (t1 - t0), ckpt


def bare_rate(ds: Path, preset: str, steps: int, warmup: int, amp: bool) -> float:
    """steps/s of a plain training loop written with lerobot's classes (bf16 autocast
    when `trainer train` uses it, as lerobot's Accelerator does)."""
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.feature_utils import dataset_to_policy_features

    p = PRESETS[preset]
    meta = LeRobotDatasetMetadata("local/pnr", root=ds)
    feats = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in feats.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in feats.items() if k not in outputs}
    cfg = ACTConfig(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        pretrained_backbone_weights=None,
        **p.policy,
    )
    policy = ACTPolicy(cfg).train()
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    delta = {"action": [i / meta.fps for i in range(cfg.chunk_size)]}
    data = LeRobotDataset("local/pnr", root=ds, delta_timestamps=delta)
    loader = torch.utils.data.DataLoader(
        data, batch_size=p.batch_size, shuffle=True, num_workers=p.num_workers, drop_last=True
    )
    opt = torch.optim.AdamW(
        policy.get_optim_params(), lr=cfg.optimizer_lr, weight_decay=cfg.optimizer_weight_decay
    )
    it = iter(loader)
    t0 = None
    for step in range(warmup + steps):
        if step == warmup:
            t0 = time.monotonic()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            loss, _ = policy.forward(pre(batch))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        opt.step()
        opt.zero_grad()
    return steps / (time.monotonic() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "small"])
    ap.add_argument("--steps", type=int, default=40, help="timed steps of `small` (tiny: x10)")
    ap.add_argument("--dataset", type=Path, help="use this dataset for `small` instead")
    ap.add_argument("--chunks", type=int, default=30, help="inference repetitions")
    ap.add_argument("--amp", default="auto", help="mixed precision as `trainer train --amp`")
    args = ap.parse_args()
    import torch

    amp = use_amp(args.amp, "cpu")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"bf16 autocast {'on' if amp else 'off'}"
    )
    work = Path(tempfile.mkdtemp(prefix="bench_train_"))
    rows = []
    try:
        for preset in args.presets:
            steps = args.steps * (10 if preset == "tiny" else 1)
            log_every = max(1, steps // 8)
            ds = args.dataset if (args.dataset and preset == "small") else dataset_for(work, preset)
            ours, ckpt = trainer_rate(
                ds, preset, steps + log_every, work / f"run_{preset}", log_every, args.amp
            )
            bare = bare_rate(ds, preset, steps, warmup=max(2, log_every), amp=amp)
            lat = raw_predict(ckpt, args.chunks, "cpu", threads=None)
            rows.append((preset, ours, bare, lat))
            print(
                f"{preset}: trainer {ours:.3f} steps/s, bare lerobot loop {bare:.3f} steps/s, "
                f"ratio {ours / bare:.2f}x; inference p50 {np.percentile(lat, 50):.1f} ms "
                f"p99 {np.percentile(lat, 99):.1f} ms per chunk",
                flush=True,
            )
        if "paper" not in args.presets:
            lat = raw_predict(make_checkpoint(work / "paper", "paper"), args.chunks, "cpu", None)
            print(
                f"paper: inference on CPU p50 {np.percentile(lat, 50):.1f} ms p99 "
                f"{np.percentile(lat, 99):.1f} ms per chunk (training it is a GPU job: bench_gpu)"
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
