"""The paper preset on a GPU: training steps/s at batch 96, inference latency per chunk.

    ./pnr py -m benchmarks.bench_gpu [--steps 200] [--batch-size 96]
    ./pnr py -m benchmarks.bench_gpu --steps 4 --batch-size 2 --device cpu   # smoke test

Builds a synthetic dataset at 480x640 with both cameras (timing does not depend on
the images' content), runs stock lerobot-train with the `paper` preset (ACT defaults,
chunk 50, FTACT state 16) and reads lerobot's own per-step update and data times;
then times preprocessor + predict_action_chunk + postprocessor on the checkpoint
(two 480x640 cameras). Prints the card's name with the figures.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.bench_policy import raw_predict, synthetic_dataset
from tests.conftest import ROOT

TIMES = re.compile(r"updt_s:([0-9.]+) data_s:([0-9.]+)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch-size", type=int, default=96)
    ap.add_argument("--device", default=None, help="default: cuda if present")
    ap.add_argument("--chunks", type=int, default=50, help="inference repetitions")
    args = ap.parse_args()
    import torch

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    card = torch.cuda.get_device_name(0) if device.startswith("cuda") else "CPU"
    work = Path(tempfile.mkdtemp(prefix="bench_gpu_"))
    try:
        synthetic_dataset(work, (480, 640), episodes=4, seconds=10.0)
        log_every = max(1, min(20, args.steps // 4))
        cmd = [
            sys.executable,
            "-m",
            "trainer",
            "train",
            "--dataset",
            str(work / "ds"),
            "--variant",
            "ftact",
            "--preset",
            "paper",
            "--out",
            str(work / "run"),
            "--steps",
            str(args.steps),
            "--batch-size",
            str(args.batch_size),
            "--device",
            device,
            "--log-freq",
            str(log_every),
        ]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stdout[-3000:] + proc.stderr[-3000:])
        times = [(float(u), float(d)) for u, d in TIMES.findall(proc.stdout)]
        steady = times[1:] or times  # the first log window includes warm-up
        updt = np.mean([u for u, _ in steady])
        data = np.mean([d for _, d in steady])
        ckpt = work / "run" / "checkpoints" / "last" / "pretrained_model"
        lat = raw_predict(ckpt, args.chunks, device, threads=None, warmup=3)
        print(
            f"card: {card}; device {device}; paper preset, batch {args.batch_size}, "
            f"{args.steps} steps (lerobot log every {log_every})"
        )
        print(
            f"training: {1 / (updt + data):.2f} steps/s ({updt * 1e3:.0f} ms update + "
            f"{data * 1e3:.0f} ms data per step), {args.batch_size / (updt + data):.0f} samples/s"
        )
        print(
            f"inference per chunk of 50 (two 480x640 cameras, state 16): p50 "
            f"{np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
