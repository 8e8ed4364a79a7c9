"""`recorder collect`: N scripted teleop episodes against the sim, recorded to MCAP.

Starts what it needs (router, sim robot, teleop bridge, recorder) as child processes
unless --connect points at a running stack; the scripted operator acts through VR
input only, so the recorded actions are what a VR session would produce. Failed
demonstrations are kept, marked `outcome: failure` in the episode metadata.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import schemas as s
from deploy.launcher import Launcher
from deploy.stack import (
    free_port,
    recorder_service,
    router_service,
    sim_service,
    stack_env,
    teleop_service,
)
from schemas import keys
from services.fabric import LivelinessWatcher, ZenohSettings, open_session, query

log = logging.getLogger(__name__)


@dataclass
class EpisodeResult:
    index: int
    seed: int
    outcome: str
    wall_s: float
    file: str | None


def collect(
    episodes: int,
    split: str,
    out: Path,
    seed: int = 0,
    clock: str = "lockstep",
    cameras: bool = True,
    connect: str | None = None,
    robot_id: str = "ghost-01",
    mistake: str | None = None,
    variation: str = "store",
) -> list[EpisodeResult]:
    from services.teleop.operator_hand import MISTAKES, Style
    from services.teleop.scripted import ScriptedOperator
    from services.teleop.settings import TeleopSettings

    if mistake is not None and mistake not in MISTAKES:
        raise ValueError(f"mistake must be one of {', '.join(MISTAKES)}, not {mistake!r}")
    out.mkdir(parents=True, exist_ok=True)
    log_dir = out / "logs"
    log_dir.mkdir(exist_ok=True)
    endpoint = connect or f"tcp/127.0.0.1:{free_port()}"
    console = Console(stderr=True)
    services = [recorder_service(robot_id, out)]
    if connect is None:  # a stack of its own: router, robot and VR bridge too
        sim = sim_service(robot_id, clock, seed, cameras, split=split, variation=variation)
        services = [router_service(endpoint), sim, teleop_service(robot_id), *services]
    launcher = Launcher(services, log_dir, env=stack_env(services, endpoint), restart=False,
                        on_event=lambda name, text: log.debug("%s: %s", name, text))  # fmt: skip
    try:
        launcher.start(ready_timeout_s=90)
        z = open_session(ZenohSettings(connect=[endpoint]))
        watcher = LivelinessWatcher(z)
        for kind in ("sim_robot", "teleop", "recorder"):
            if not watcher.wait_for(kind, robot_id, timeout=90):
                raise RuntimeError(f"{kind} did not come up (logs in {log_dir})")
        op = ScriptedOperator(
            TeleopSettings(
                robot_id=robot_id,
                zenoh=ZenohSettings(connect=[endpoint]),
                operator="scripted",
            ),
            z,
        )
        results: list[EpisodeResult] = []
        with Progress(
            TextColumn("[bold]collect[/bold] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        ) as bar:
            task = bar.add_task(split, total=episodes)
            for i in range(episodes):
                t0 = time.monotonic()
                before = set(out.glob("*.mcap"))
                reply = query(
                    z,
                    keys.sim_reset(robot_id),
                    s.SimResetRequest(seed=seed + i, split=split, variation=variation),
                    s.SimResetReply,
                    timeout=60,
                )
                if not reply.ok:
                    raise RuntimeError(f"sim reset failed: {reply.reason}")
                time.sleep(0.3)
                try:
                    op.reseed(seed + i)  # the operator's style belongs to the scenario
                    style = Style.draw(op.rng)
                    if mistake is not None:
                        style = dataclasses.replace(style, mistake=mistake)
                    outcome = op.episode(style).value
                except (TimeoutError, RuntimeError) as err:
                    outcome = f"error: {err}"
                time.sleep(1.0)  # let the recorder close the file
                new = sorted(set(out.glob("*.mcap")) - before)
                results.append(
                    EpisodeResult(
                        i, seed + i, outcome, time.monotonic() - t0, str(new[-1]) if new else None
                    )
                )
                bar.update(
                    task,
                    advance=1,
                    description=f"{split}: {sum(r.outcome == 'success' for r in results)}"
                    f" ok / {len(results)}",
                )
        op.close()
        watcher.close()
        z.close()
        return results
    finally:
        launcher.stop()


def print_summary(results: list[EpisodeResult], console: Console | None = None) -> None:
    console = console or Console()
    table = Table(title="collected episodes")
    for col in ("#", "seed", "outcome", "wall (s)", "file"):
        table.add_column(col)
    for r in results:
        table.add_row(
            str(r.index),
            str(r.seed),
            r.outcome,
            f"{r.wall_s:.1f}",
            Path(r.file).name if r.file else "MISSING",
        )
    console.print(table)
    ok = sum(r.outcome == "success" for r in results)
    console.print(f"{ok}/{len(results)} successful; failed demonstrations are kept and marked")
