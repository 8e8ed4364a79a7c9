"""Where the test suite's CPU goes: per test and per module, on the suite's own workers.

    ./pnr py -m benchmarks.bench_suite [--out FILE] [-- PYTEST ARGS]
    ./pnr py -m benchmarks.bench_suite --read FILE

Runs `./pnr test` (the README's command, CI's) with `PNR_TEST_CPU_LOG` set: tests/conftest.py
then appends each test's CPU seconds (its worker and every process below it, setup and
teardown included, module fixtures with the module's first test) and wall seconds. On two
cores a suite that keeps both busy takes at least its CPU over two, so the CPU table says
what a shorter suite has to cut; the wall figures say where a worker waits.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def report(log: Path, wall: float | None, top: int) -> None:
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    cpu = sum(r["cpu_s"] for r in rows)
    busy = f", {wall / 60:.1f} min of wall time: {cpu / wall:.2f} cores busy" if wall else ""
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; "
          f"{len(rows)} tests, {cpu / 60:.1f} CPU-minutes{busy}")  # fmt: skip
    modules: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        m = modules[r["test"].split("::")[0]]
        m[0] += r["cpu_s"]
        m[1] += r["wall_s"]
        m[2] += 1
    print("\n| module | tests | CPU s | share | wall s |\n|---|---|---|---|---|")
    for name, (c, w, n) in sorted(modules.items(), key=lambda kv: -kv[1][0]):
        print(f"| {name} | {n} | {c:.0f} | {100 * c / cpu:.1f}% | {w:.0f} |")
    print(f"\n| test (top {top} by CPU) | CPU s | wall s |\n|---|---|---|")
    for r in sorted(rows, key=lambda r: -r["cpu_s"])[:top]:
        print(f"| {r['test']} | {r['cpu_s']:.1f} | {r['wall_s']:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/pnr_suite_cpu.jsonl"))
    ap.add_argument("--read", type=Path, help="only report an existing log")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("pytest_args", nargs="*", help="after --: passed to ./pnr test")
    args = ap.parse_args()
    if args.read:
        return report(args.read, None, args.top)
    args.out.unlink(missing_ok=True)
    t = time.monotonic()
    rc = subprocess.call([str(ROOT / "pnr"), "test", *args.pytest_args], cwd=ROOT,
                         env={**os.environ, "PNR_TEST_CPU_LOG": str(args.out)})  # fmt: skip
    wall = time.monotonic() - t
    print(f"\n./pnr test exited {rc}")
    report(args.out, wall, args.top)
    sys.exit(rc)


if __name__ == "__main__":
    main()
