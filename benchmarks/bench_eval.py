"""Lockstep evaluation throughput, and where its CPU time goes, process by process.

    ./pnr py -m benchmarks.bench_eval [--checkpoint CKPT] [--trials 6] [--workers 2]
        [--max-sim-s 10] [--lockstep-images all|wanted|both]

Runs `trainer eval`'s own stack (router, one lockstep sim robot per worker with both
cameras, one policy server) for a few trials and samples the CPU time of every process
of it. On a 2-core machine the trials are CPU bound, so CPU seconds per simulated
second, by process, is where the time goes: physics and publishing (sim), the camera
render workers (render + JPEG), the policy server (JPEG decode, resize, lerobot), the
router, and this process (the judge and the stage detectors). Without --checkpoint
a small-preset checkpoint trained for 1 step is built (timing does not depend on the
weights, but outcomes do, so trials may end early; sim s per wall s is the figure).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

import psutil

from trainer.evaluate import EvalRequest, evaluate


def role(p: psutil.Process, me: int) -> str:
    try:
        cmd = " ".join(p.cmdline())
        parent = p.parent()
        pcmd = " ".join(parent.cmdline()) if parent else ""
    except psutil.Error:
        return "gone"
    if "-m sim_robot" in cmd:
        return "sim: physics, publishing"
    if "multiprocessing" in cmd and "-m sim_robot" in pcmd:
        return "sim: render workers (render + JPEG)"
    if "services.policy_server" in cmd:
        return "policy server"
    if "deploy router" in cmd:
        return "router"
    if p.pid == me:
        return "eval client (judge, detectors)"
    return "other"


class CpuSampler(threading.Thread):
    """The last seen CPU time (user + system) of this process and each descendant."""

    def __init__(self):
        super().__init__(daemon=True)
        self.me = os.getpid()
        self.seen: dict[int, tuple[str, float]] = {}
        self.history: list[tuple[float, dict[str, float]]] = []
        self.stop = threading.Event()

    def sample(self) -> None:
        me = psutil.Process(self.me)
        for p in [me, *me.children(recursive=True)]:
            try:
                t = p.cpu_times()
                name = self.seen.get(p.pid, (None,))[0] or role(p, self.me)
                self.seen[p.pid] = (name, t.user + t.system)
            except psutil.Error:
                pass

    def run(self) -> None:
        while not self.stop.wait(0.5):
            self.sample()
            self.history.append((time.monotonic(), self.by_role()))

    def between(self, t0: float, t1: float) -> dict[str, float]:
        """CPU seconds by role spent between two instants (the nearest samples)."""
        a = min(self.history, key=lambda h: abs(h[0] - t0))[1]
        b = min(self.history, key=lambda h: abs(h[0] - t1))[1]
        return {k: v - a.get(k, 0.0) for k, v in b.items()}

    def by_role(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, cpu in self.seen.values():
            out[name] = out.get(name, 0.0) + cpu
        return out


def measure(ckpt: Path, args, images: str, threads: int | None) -> dict:
    """One evaluation with its own stack; figures over the window after every robot's
    first trial (that one also waits for the server's checkpoint load)."""
    sampler = CpuSampler()
    sampler.start()
    ended: list[tuple[float, dict]] = []
    t0 = time.monotonic()
    evaluate(
        EvalRequest(
            checkpoint=ckpt,
            trials=args.trials,
            workers=args.workers,
            max_sim_s=args.max_sim_s,
            seed=args.seed,
            lockstep_images=images,
            policy_threads=threads,
            log_dir=Path(tempfile.mkdtemp(prefix="bench_eval_logs_")),
        ),
        progress=lambda t: ended.append((time.monotonic(), t)),
    )
    wall = time.monotonic() - t0
    sampler.stop.set()
    first: dict[str, float] = {}
    for end, t in ended:
        first.setdefault(t["robot"], end)
    start, stop = max(first.values()), max(e for e, _ in ended)
    if stop - start < 1.0:
        raise SystemExit("too few trials for a steady window: pass --trials > 2 x --workers")
    sim_in = 0.0  # each trial's sim seconds inside the window, at its mean rate
    for end, t in ended:
        overlap = max(0.0, min(end, stop) - max(end - t["wall_s"], start))
        sim_in += t["sim_s"] * overlap / t["wall_s"]
    trials = [t for _, t in ended]
    return {
        "images": images,
        "trials": trials,
        "wall": wall,
        "window": stop - start,
        "sim_in": sim_in,
        "rate": sim_in / (stop - start),
        "one_trial": sum(t["sim_s"] for t in trials) / sum(t["wall_s"] for t in trials),
        "cpu": sampler.between(start, stop),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--checkpoint", type=Path)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-sim-s", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--lockstep-images", choices=["all", "wanted", "both"], default="both",
        help="all: every camera sample rendered, the server's 2 threads per inference (the "
        "old evaluation); wanted: trainer eval's defaults (only the images the policy "
        "reads, the cores shared among the workers); both: one of each, side by side",
    )  # fmt: skip
    args = ap.parse_args()
    ckpt = args.checkpoint
    if ckpt is None:
        from benchmarks.bench_policy import make_checkpoint

        ckpt = make_checkpoint(Path(tempfile.mkdtemp(prefix="bench_eval_")), "small")
    modes = ["all", "wanted"] if args.lockstep_images == "both" else [args.lockstep_images]
    # before: every sample rendered and the server's 2 threads per inference (as until
    # 2026-12-17); after: trainer eval's defaults (wanted images, the cores shared out)
    runs = [measure(ckpt, args, m, 2 if m == "all" else None) for m in modes]
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; "
        f"{args.trials} trials of at most {args.max_sim_s:.0f} sim s, {args.workers} workers, "
        f"checkpoint {ckpt}"
    )
    for r in runs:
        print(
            f"\nlockstep images {r['images']}: {r['rate']:.3f} sim s per wall s with "
            f"{args.workers} workers ({r['sim_in']:.1f} sim s in a {r['window']:.0f} s window "
            f"after each robot's first trial; whole run {r['wall']:.0f} s), one trial "
            f"{r['one_trial']:.3f}; {3600 * r['rate'] / 45:.0f} trials per hour at 45 s"
        )
        for t in r["trials"]:
            print(
                f"  trial {t['seed']} on {t['robot']}: {t['sim_s']:.1f} sim s in "
                f"{t['wall_s']:.1f} s, {t['policy_chunks']} chunks, server inference p50 "
                f"{t['inference_p50_ms']:.0f} ms, success {t['success']}"
            )
    names = sorted({k for r in runs for k in r["cpu"] if k != "gone"},
                   key=lambda k: -runs[0]["cpu"].get(k, 0.0))  # fmt: skip
    print("\nCPU seconds per simulated second, in the window:")
    print("| process | " + " | ".join(r["images"] for r in runs) + " |")
    print("|---|" + "---|" * len(runs))
    for k in names:
        cells = [f"{r['cpu'].get(k, 0.0) / r['sim_in']:.3f}" for r in runs]
        print(f"| {k} | " + " | ".join(cells) + " |")
    print("| all | " + " | ".join(
        f"{sum(v for n, v in r['cpu'].items() if n != 'gone') / r['sim_in']:.3f}" for r in runs
    ) + " |")  # fmt: skip
    if len(runs) == 2:
        print(f"\nwanted / all, sim s per wall s: {runs[1]['rate'] / runs[0]['rate']:.2f}x")


if __name__ == "__main__":
    main()
