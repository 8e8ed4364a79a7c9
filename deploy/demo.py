"""The main job, as far as the stack is built: one scripted teleop PnR, recorded.

Starts the embedded stack (router, sim robot in lockstep with cameras, teleop
bridge, recorder) as child processes, lets the scripted operator do one
Pick-and-Reorient through VR input, and summarises the recorded episode: outcome,
ground-truth stage timeline, wrist-force peaks and the MCAP path. The policy server
and supervisor (issue 7) turn this into the REST-triggered recovery demo.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

import schemas as s
from recorder.collect import collect
from recorder.mcap_io import read_messages
from sim_robot.judge import StageJudge

PENDING = {
    "services.policy_server": "issue 7 (FTACT inference)",
    "services.supervisor": "issue 7 (REST recovery, detectors, handover)",
}


def summarise(path: Path) -> dict:
    judge = StageJudge()
    forces = []
    for r in read_messages(path):
        if r.key.endswith("sim/truth"):
            judge.update(s.decode(s.SimTruth, r.data))
        elif r.key.endswith("state/wrench"):
            w = s.decode(s.Wrench, r.data)
            forces.append([*w.force, *w.torque])
    f = np.array(forces) if forces else np.zeros((1, 6))
    return {
        "judge": judge.result,
        "peak_fx": float(np.max(np.abs(f[:, 0]))),
        "peak_ty": float(np.max(np.abs(f[:, 4]))),
    }


def run_demo(out: Path, seed: int, console: Console) -> int:
    t0 = time.monotonic()
    console.print(
        "[bold]PnR demo[/bold]: router, sim robot (lockstep, cameras), teleop bridge,"
        " recorder; the scripted operator recovers a fallen bottle through VR input"
    )
    results = collect(1, "trained", out, seed=seed)
    r = results[0]
    table = Table(title=f"episode (scenario {r.seed})")
    table.add_column("item")
    table.add_column("value")
    table.add_row("operator's outcome", r.outcome)
    if r.file:
        info = summarise(Path(r.file))
        res = info["judge"]
        for stage, t in res.stages.items():
            table.add_row(f"ground truth: {stage}", "-" if t is None else f"at {t:.1f} s")
        table.add_row(
            "ground truth verdict",
            "success" if res.success else f"failed ({res.failure or 'stage not reached'})",
        )
        table.add_row(
            "wrist force x / torque y peaks", f"{info['peak_fx']:.1f} N / {info['peak_ty']:.1f} N m"
        )
        table.add_row("MCAP", r.file)
        table.add_row("inspect it", f"python -m recorder inspect {r.file}")
    for pkg, why in PENDING.items():
        table.add_row(pkg, f"not built yet: {why}")
    table.add_row("wall time", f"{time.monotonic() - t0:.0f} s")
    console.print(table)
    return 0 if r.outcome == "success" else 1
