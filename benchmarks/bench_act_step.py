"""ACT's training step alone (the small preset's model, random batches, no data loader):
what the model's arithmetic costs on this CPU, and the ways of running it.

    ./pnr py -m benchmarks.bench_act_step                       # 1 process x 2 threads
    ./pnr py -m benchmarks.bench_act_step --procs 2 --threads 1 # two runs side by side
    ./pnr py -m benchmarks.bench_act_step --threads 1 --compile # eager vs torch.compile

The campaign trains FTACT and ACT side by side, one thread each; whether that costs the
same as one run after the other with both threads, and whether torch.compile (inductor
on CPU) makes the step cheaper, are what this answers. With --compile the same process
times an eager and a compiled copy of the same weights in alternating order.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


def policy():
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    from trainer.presets import PRESETS

    small = PRESETS["small"]
    h, w = small.image_size
    feats = {
        "observation.state": PolicyFeature(FeatureType.STATE, (16,)),  # joints + wrench
        "observation.images.head": PolicyFeature(FeatureType.VISUAL, (3, h, w)),
        "observation.images.gripper": PolicyFeature(FeatureType.VISUAL, (3, h, w)),
    }
    cfg = ACTConfig(
        input_features=feats,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (10,))},
        pretrained_backbone_weights=None,
        device="cpu",
        **{k: v for k, v in small.policy.items() if not k.startswith("optimizer")},
    )
    return ACTPolicy(cfg), small.batch_size, (h, w)


def stepper(model, batch_size: int, size: tuple[int, int]):
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=1e-5)
    chunk = model.config.chunk_size

    def step() -> float:
        b = {
            "observation.state": torch.randn(batch_size, 16),
            "observation.images.head": torch.rand(batch_size, 3, *size),
            "observation.images.gripper": torch.rand(batch_size, 3, *size),
            "action": torch.randn(batch_size, chunk, 10),
            "action_is_pad": torch.zeros(batch_size, chunk, dtype=torch.bool),
        }
        t0 = time.perf_counter()
        loss, _ = model.forward(b)
        loss.backward()
        opt.step()
        opt.zero_grad()
        return time.perf_counter() - t0

    return step


def one(args) -> None:
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model, batch_size, size = policy()
    ways = {"eager": stepper(model, batch_size, size)}
    if args.compile:
        twin, _, _ = policy()
        twin.load_state_dict(model.state_dict())
        twin.model = torch.compile(twin.model)
        ways["compiled"] = stepper(twin, batch_size, size)
    for name, step in ways.items():
        t0 = time.perf_counter()
        step()
        print(f"{name}: first step (warm-up, compile) {time.perf_counter() - t0:.1f} s", flush=True)
    times: dict[str, list[float]] = {name: [] for name in ways}
    order = list(ways)
    for i in range(args.steps):
        for name in order if i % 2 == 0 else order[::-1]:
            times[name].append(ways[name]())
    for name, ts in times.items():
        print(
            f"{name}, {args.threads} thread(s): median {statistics.median(ts):.2f} s a step "
            f"({', '.join(f'{t:.2f}' for t in ts)})",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="torch threads per process")
    ap.add_argument("--procs", type=int, default=1, help="processes stepping side by side")
    ap.add_argument("--steps", type=int, default=6, help="timed steps (per way)")
    ap.add_argument("--compile", action="store_true", help="also a torch.compile'd copy")
    args = ap.parse_args()
    if args.procs == 1:
        one(args)
        return
    cmd = [sys.executable, "-m", "benchmarks.bench_act_step", "--threads", str(args.threads)]
    cmd += ["--steps", str(args.steps)] + (["--compile"] if args.compile else [])
    procs = [subprocess.Popen(cmd) for _ in range(args.procs)]
    sys.exit(max(p.wait() for p in procs))


if __name__ == "__main__":
    main()
