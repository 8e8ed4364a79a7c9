"""predict_action_chunk on a CPU by memory layout and batch, alternated in one process.

    ./pnr py -m benchmarks.bench_layout [--preset small] [--threads 1] [--chunks 25]
    ./pnr py -m benchmarks.bench_layout --backward [--threads 2] [--batch 32]

Why the policy server loads CPU checkpoints channels-last: the same small-preset
checkpoint (1 training step; timing does not depend on the weights) four ways on the
same preprocessed observation (a rendered gripper frame and head panorama): lerobot's
model as it loads with the server's inputs (the decoded HWC images, permuted, are
already channels-last strided), with contiguous NCHW inputs (as lerobot's dataloader
gives them), with channels-last weights (what `LoadedPolicy` does now), and a batch of
two observations (what batching two evaluation workers' inferences would give, per
observation). Also the largest difference between the layouts' chunks.

`--backward`: what the layout would give training instead, the small preset's backbone
(ResNet18 to layer4, as lerobot's ACT uses it) forward and backward over a batch's
images (two cameras, 96x128), NCHW against channels-last weights with NCHW and with
channels-last inputs, and NCHW weights with channels-last inputs, alternated.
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
    ap.add_argument("--backward", action="store_true", help="time training's backbone instead")
    ap.add_argument("--batch", type=int, default=32, help="--backward: samples per batch")
    args = ap.parse_args()
    if args.backward:
        return backward(args)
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
    print_ways(ms, "channels-last weights (the server now)", "x channels-last", slower=True)
    print(f"largest difference between the NCHW and channels-last chunks: {diff:.2e}")


def print_ways(
    ms: dict[str, list[float]], ref: str, ratio: str, slower: bool, digits: int = 1
) -> None:
    """The ways' p50 and p90 (ms) and each p50 against `ref`'s: as a time ratio (slower) or
    as a speed-up."""
    print(f"| way | p50 (ms) | p90 | {ratio} |\n|---|---|---|---|")
    base = np.percentile(ms[ref], 50)
    for name, v in ms.items():
        p50 = np.percentile(v, 50)
        x = p50 / base if slower else base / p50
        print(f"| {name} | {p50:.{digits}f} | {np.percentile(v, 90):.{digits}f} | {x:.2f}x |")


def backward(args) -> None:
    import torch
    import torchvision

    torch.set_num_threads(args.threads)

    def backbone():
        torch.manual_seed(0)
        return torch.nn.Sequential(*list(torchvision.models.resnet18().children())[:-2])

    nchw, cl = backbone(), backbone().to(memory_format=torch.channels_last)
    x = torch.randn(2 * args.batch, 3, 96, 128)  # two cameras per sample
    ways = {
        "NCHW": (nchw, x),
        "channels-last weights, NCHW inputs": (cl, x),
        "channels-last weights and inputs": (cl, x.contiguous(memory_format=torch.channels_last)),
        # the one that needs no change to how lerobot saves a checkpoint: weights, their
        # gradients and the optimizer's state stay NCHW, only the backbone's input turns
        # (tried in lerobot-train, 2026-12-18: 0.91-0.97x, see docs/BENCHMARKS.md)
        "NCHW weights, channels-last inputs": (
            nchw,
            x.contiguous(memory_format=torch.channels_last),
        ),
    }
    ms: dict[str, list[float]] = {k: [] for k in ways}
    for i in range(args.chunks + 2):
        for name, (net, inputs) in ways.items():
            net.zero_grad()
            t = time.perf_counter()
            net(inputs).sum().backward()
            if i >= 2:
                ms[name].append((time.perf_counter() - t) * 1e3)
    print(f"machine: {platform.node()} {platform.machine()}, {args.threads} torch threads, "
          f"{2 * args.batch} images of 96x128, forward + backward")  # fmt: skip
    print_ways(ms, "NCHW", "x NCHW", slower=False, digits=0)


if __name__ == "__main__":
    main()
