"""What a process of the stack spends importing, with and without cached bytecode.

    ./pnr py -m benchmarks.bench_imports [--repeats 3]

Why `./pnr setup` installs with `uv sync --compile-bytecode`: where PYTHONDONTWRITEBYTECODE
is set (our CI machines set it), Python never writes __pycache__, so without bytecode
compiled at install every process compiles torch, lerobot and the rest from source again.
Each entry point's imports run in a fresh interpreter, alternately with the venv's
bytecode and with an empty PYTHONPYCACHEPREFIX (Python then finds no bytecode and
compiles, as in a venv installed without it); CPU seconds of the child, medians.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile

IMPORTS = {
    "policy server, trainer, eval (lerobot ACT)": "import lerobot.policies.act.modeling_act, "
    "lerobot.policies.factory, lerobot.datasets.lerobot_dataset",
    "sim robot (mujoco, zenoh, pydantic)": "import sim_robot.__main__, sim_robot.model.robot",
    "recorder": "import recorder.record",
    "supervisor": "import services.supervisor.__main__",
}


def child_cpu(code: str, env: dict) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cached = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    with tempfile.TemporaryDirectory() as empty:
        fresh = {**cached, "PYTHONPYCACHEPREFIX": empty}
        print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores")
        print("| imports of | CPU s, compiled at install | CPU s, no bytecode | saved |")
        print("|---|---|---|---|")
        for name, code in IMPORTS.items():
            with_pyc, without = [], []
            for _ in range(args.repeats):
                with_pyc.append(child_cpu(code, cached))
                without.append(child_cpu(code, fresh))
            a, b = statistics.median(with_pyc), statistics.median(without)
            print(f"| {name} | {a:.2f} | {b:.2f} | {b - a:.2f} s ({b / a:.1f}x) |")


if __name__ == "__main__":
    main()
