"""Scripted operator success rate over many seeds, judged by the ground-truth judge.

    ./pnr py -m benchmarks.bench_operator [--seeds 50] [--split trained|untrained|both]
        [--variation store|none] [--seed S]

Real processes (router, lockstep sim robot without cameras, teleop bridge); the
operator acts through VR input only. Cameras do not change the physics, so they
are off to keep the run short.
"""

from __future__ import annotations

import argparse
import signal
import time

import schemas as s
from schemas import keys
from services.fabric import TypedSubscriber, ZenohSettings, open_session, query
from services.fabric.cli import raise_interrupt
from services.teleop.scripted import ScriptedOperator
from services.teleop.settings import TeleopSettings
from sim_robot.judge import StageJudge
from tests.conftest import free_port, spawn, stop


def run_split(
    z, endpoint: str, split: str, seeds: int, variation: str = "store", first: int = 0
) -> list[dict]:
    op = ScriptedOperator(TeleopSettings(zenoh=ZenohSettings(connect=[endpoint]), seed=7), z)
    truths: list[s.SimTruth] = []
    sub = TypedSubscriber(z, keys.sim_truth("ghost-01"), s.SimTruth, lambda m, _k: truths.append(m))
    rows = []
    for seed in range(first, first + seeds):
        reply = query(
            z,
            keys.sim_reset("ghost-01"),
            s.SimResetRequest(seed=seed, split=split, variation=variation),
            s.SimResetReply,
            timeout=30,
        )
        time.sleep(0.2)
        truths.clear()
        t0 = time.monotonic()
        op.reseed(seed)  # the operator's style belongs to the scenario (as in collect)
        outcome = op.episode()
        judge = StageJudge()
        for t in list(truths):
            judge.update(t)
        rows.append(
            {
                "seed": seed,
                "kind": reply.scenario["kinds"][0],
                "operator": outcome.value,
                "reached": judge.result.reached,
                "success": judge.result.success,
                "failure": judge.result.failure,
                "wall_s": time.monotonic() - t0,
                "sim_s": judge.result.last_t,
            }
        )
        print(rows[-1], flush=True)
    sub.close()
    op.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--split", default="both")
    ap.add_argument("--variation", default="store", help="store (default) or none")
    ap.add_argument("--seed", type=int, default=0, help="first scenario seed")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, raise_interrupt)  # a kill stops the stack it started too
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = [spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")]
    procs.append(
        spawn(
            "-m",
            "sim_robot",
            "--connect",
            endpoint,
            "--clock",
            "lockstep",
            "--no-cameras",
            ready="ready",
            timeout=90,
        )
    )
    procs.append(spawn("-m", "services.teleop", "--connect", endpoint, ready="ready"))
    z = open_session(ZenohSettings(connect=[endpoint]))
    results = {}
    try:
        for split in ["trained", "untrained"] if args.split == "both" else [args.split]:
            results[split] = run_split(z, endpoint, split, args.seeds, args.variation, args.seed)
    finally:
        z.close()
        for p in reversed(procs):
            stop(p)
    print("\n| split | seeds | pick | press | place (success) | mean sim s | failures |")
    print("|---|---|---|---|---|---|---|")
    for split, rows in results.items():
        n = len(rows)
        stage = {st: sum(st in r["reached"] for r in rows) for st in ("pick", "press", "place")}
        ok = sum(r["success"] for r in rows)
        fails = (
            ", ".join(
                f"seed {r['seed']} {r['kind']} ({'/'.join(r['reached']) or 'none'})"
                for r in rows
                if not r["success"]
            )
            or "none"
        )
        mean_sim = sum(r["sim_s"] for r in rows) / n
        print(
            f"| {split} | {n} | {100 * stage['pick'] / n:.0f}% | {100 * stage['press'] / n:.0f}% "
            f"| {100 * ok / n:.0f}% | {mean_sim:.1f} | {fails} |"
        )


if __name__ == "__main__":
    main()
