"""predict_action_chunk on a CPU by memory layout and batch, alternated in one process.

    ./pnr py -m benchmarks.bench_layout [--preset small] [--threads 1] [--chunks 25]

Why the policy server loads CPU checkpoints channels-last: the same small-preset
checkpoint (1 training step; timing does not depend on the weights) four ways on the
same preprocessed observation (a rendered gripper frame and head panorama): lerobot's
model as it loads with the server's inputs (the decoded HWC images, permuted, are
already channels-last strided), with contiguous NCHW inputs (as lerobot's dataloader
gives them), with channels-last weights (what `LoadedPolicy` does now), and a batch of
two observations (what batching two evaluation workers' inferences would give, per
observation). Also the largest difference between the layouts' chunks.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--chunks", type=int, default=25, help="timed chunks per way")
    ap.add_argument("--checkpoint", type=Path, help="default: the preset's shape, 1 step")
    args = ap.parse_args()
    import torch

    from benchmarks.bench_policy import camera_jpegs, make_checkpoint
    from services.policy_server.checkpoint import LoadedPolicy, Observation

    torch.set_num_threads(args.threads)
    ckpt = args.checkpoint or make_checkpoint(Path(tempfile.mkdtemp(prefix="bench_layout_")),
                                              args.preset)  # fmt: skip
    nchw = LoadedPolicy(ckpt, "cpu")
    nchw.policy.to(memory_format=torch.contiguous_format)  # as lerobot loads it
    cl = LoadedPolicy(ckpt, "cpu")  # channels-last weights: the server's default on a CPU
    obs = Observation(tick=0, joints=[0.0] * 10, force=[0.0] * 3, torque=[0.0] * 3,
                      images=camera_jpegs())  # fmt: skip
    with torch.inference_mode():
        pre = nchw.pre(nchw.batch(obs))
        flat = {k: (v.contiguous() if hasattr(v, "contiguous") else v) for k, v in pre.items()}
        two = {k: (torch.cat([v, v]) if hasattr(v, "shape") else v) for k, v in pre.items()}
        ways = {  # name: (model, inputs, observations per call)
            "as lerobot loads it, the server's inputs": (nchw, pre, 1),
            "as lerobot loads it, contiguous inputs": (nchw, flat, 1),
            "channels-last weights (the server now)": (cl, pre, 1),
            "batch of 2, per observation": (nchw, two, 2),
        }
        a = nchw.policy.predict_action_chunk(flat)
        diff = float((a - cl.policy.predict_action_chunk(pre)).abs().max())
        ms: dict[str, list[float]] = {k: [] for k in ways}
        for i in range(args.chunks + 3):
            for name, (pol, inputs, n) in ways.items():
                t = time.perf_counter()
                pol.policy.predict_action_chunk(inputs)
                if i >= 3:
                    ms[name].append((time.perf_counter() - t) * 1e3 / n)
    print(f"machine: {platform.node()} {platform.machine()}, {args.threads} torch threads, "
          f"checkpoint {ckpt}")  # fmt: skip
    print("| way | p50 (ms) | p90 | x channels-last |\n|---|---|---|---|")
    ref = np.percentile(ms["channels-last weights (the server now)"], 50)
    for name, v in ms.items():
        p50 = np.percentile(v, 50)
        print(f"| {name} | {p50:.1f} | {np.percentile(v, 90):.1f} | {p50 / ref:.2f}x |")
    print(f"largest difference between the NCHW and channels-last chunks: {diff:.2e}")


if __name__ == "__main__":
    main()
