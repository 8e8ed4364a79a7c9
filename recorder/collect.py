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


FINISHED = "teleop session stopped"  # the recorder's stop reason for a whole episode


def finished_seeds(out: Path, split: str, first: int, episodes: int) -> set[int]:
    """The scenario seeds of [first, first + episodes) that `out` already holds a whole
    episode of. Files there that are not (an episode the recorder closed when it was
    stopped, or one without a summary: a killed recorder) move to out/unfinished, where
    `recorder repair` can still read them, so a rerun records those seeds again."""
    from recorder.mcap_io import read_metadata

    done: set[int] = set()
    for path in sorted(out.glob("*.mcap")):
        try:
            meta = read_metadata(path).get("episode", {})
            seed = int(meta["scenario_seed"])
            whole = meta.get("stop_reason") == FINISHED and meta.get("scenario_split") == split
        except Exception:  # noqa: BLE001 - no summary or no episode record: not whole
            seed, whole = None, False
        if seed is not None and not first <= seed < first + episodes:
            continue  # another collection's: not ours to judge
        if whole and seed not in done:
            done.add(seed)
            continue
        (out / "unfinished").mkdir(exist_ok=True)
        path.rename(out / "unfinished" / path.name)
        why = "a second episode of its seed" if whole else "not a whole episode"
        log.warning("%s is %s: moved to %s/unfinished", path.name, why, out)
    return done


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
    resume: bool = False,
    edge_error_mm: float = 0.0,
    press_from_mm: float = 35.0,
) -> list[EpisodeResult]:
    from services.teleop.operator_hand import MISTAKES, Style
    from services.teleop.scripted import ScriptedOperator
    from services.teleop.settings import TeleopSettings

    if mistake is not None and mistake not in MISTAKES:
        raise ValueError(f"mistake must be one of {', '.join(MISTAKES)}, not {mistake!r}")
    out.mkdir(parents=True, exist_ok=True)
    done = finished_seeds(out, split, seed, episodes) if resume else set()
    todo = [seed + i for i in range(episodes) if seed + i not in done]
    if not todo:
        return []
    log_dir = out / "logs"
    log_dir.mkdir(exist_ok=True)
    endpoint = connect or f"tcp/127.0.0.1:{free_port()}"
    console = Console(stderr=True)
    services = [recorder_service(robot_id, out)]
    if connect is None:  # a stack of its own: router, robot and VR bridge too
        sim = sim_service(robot_id, clock, todo[0], cameras, split=split, variation=variation)
        services = [router_service(endpoint), sim, teleop_service(robot_id), *services]
    launcher = Launcher(services, log_dir, env=stack_env(services, endpoint), restart=False,
                        on_event=lambda name, text: log.debug("%s: %s", name, text))  # fmt: skip
    z = watcher = op = None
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
            task = bar.add_task(split, total=len(todo))
            for i, scenario in enumerate(todo):
                t0 = time.monotonic()
                before = set(out.glob("*.mcap"))
                reply = query(
                    z,
                    keys.sim_reset(robot_id),
                    s.SimResetRequest(seed=scenario, split=split, variation=variation),
                    s.SimResetReply,
                    timeout=60,
                )
                if not reply.ok:
                    raise RuntimeError(f"sim reset failed: {reply.reason}")
                time.sleep(0.3)
                try:
                    op.reseed(scenario)  # the operator's style belongs to the scenario
                    style = Style.draw(op.rng)
                    if mistake is not None:
                        style = dataclasses.replace(style, mistake=mistake)
                    if edge_error_mm > 0:  # drawn after the style: other draws unchanged
                        error = float(op.rng.uniform(-edge_error_mm, edge_error_mm)) / 1000
                        style = dataclasses.replace(style, edge_error=error)
                    style = dataclasses.replace(style, press_setback=press_from_mm / 1000)
                    outcome = op.episode(style).value
                except (TimeoutError, RuntimeError) as err:
                    outcome = f"error: {err}"
                time.sleep(1.0)  # let the recorder close the file
                new = sorted(set(out.glob("*.mcap")) - before)
                results.append(
                    EpisodeResult(
                        i, scenario, outcome, time.monotonic() - t0, str(new[-1]) if new else None
                    )
                )
                bar.update(
                    task,
                    advance=1,
                    description=f"{split}: {sum(r.outcome == 'success' for r in results)}"
                    f" ok / {len(results)}",
                )
        return results
    finally:  # an interrupt too: a session left open can hang the interpreter's exit
        for part in (op, watcher, z):
            if part is not None:
                part.close()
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
