"""How many of a policy's escalated recoveries the scripted operator finishes.

    ./pnr py -m benchmarks.bench_takeover [--checkpoint models/ftact] [--recoveries 30]
        [--out runs/takeover] [--split trained] [--seed 2000000]

The flywheel's round 0 without its fine-tune: K recoveries through the real stack
(POST /v1/recoveries, supervisor, policy server, lockstep sim robot, the stand-in on
every handover), journalled and resumable (runs again skip the seeds done). Run it from
two checkouts on the same seeds to compare two versions of the stand-in, paired by seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trainer.flywheel import FlywheelRequest, run_recoveries, truth_standing
from trainer.stats import wilson


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("models/ftact"))
    ap.add_argument("--recoveries", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("runs/takeover"))
    ap.add_argument("--split", default="trained", choices=["trained", "untrained"])
    ap.add_argument("--seed", type=int, default=FlywheelRequest.seed)
    a = ap.parse_args()
    req = FlywheelRequest(
        checkpoint=a.checkpoint, dataset=Path(), out=a.out, recoveries=a.recoveries,
        split=a.split, seed=a.seed,
    )  # fmt: skip
    rows = run_recoveries(req, 0, req.checkpoint, print)
    esc = [r for r in rows if r["escalated"]]
    done = sum(r["state"] == "resolved_by_operator" for r in esc)
    lo, hi = wilson(done, len(esc)) if esc else (0.0, 0.0)
    k = truth_standing(rows)  # (journals from before 2026-12-24 kept no truth)
    standing = "not kept" if k is None else f"{k}/{len(rows)}"
    print(
        f"escalated {len(esc)}/{len(rows)}; the operator finished {done}/{len(esc)} "
        f"[{100 * lo:.0f}-{100 * hi:.0f}]%; bottle standing at the end {standing}"
        f"; journal {a.out / 'round_0' / 'recoveries.jsonl'}"
    )


if __name__ == "__main__":
    main()
