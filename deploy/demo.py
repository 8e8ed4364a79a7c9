"""The main job: the embedded stack, one PnR recovery triggered over REST, and its summary.

`deploy demo` starts the stack (router, lockstep sim robot with a fallen bottle,
recorder, scripted operator on standby, policy server, supervisor), POSTs
/v1/recoveries, prints the recovery's events live from its SSE stream, and ends
with a summary: outcome, stage timeline, escalation, ground truth, MCAP files and
the F/T plot. Lockstep, so the outcome does not depend on this machine's speed.

Checkpoint: --checkpoint, else the best FTACT run under runs/ or the one shipped in
models/ftact (preset paper > small > tiny, then the newest). With none, the demo makes
one first (one scripted episode -> dataset -> 20 tiny training steps) so the whole path
runs; a tiny policy cannot do PnR, so expect the supervisor to escalate and the
operator to finish.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
from rich.console import Console
from rich.table import Table

import schemas as s
from deploy.launcher import Launcher
from deploy.stack import Service, embedded_stack, router_service, stack_env
from recorder.mcap_io import read_messages
from sim_robot.judge import StageJudge

PRESET_RANK = {"paper": 3, "small": 2, "tiny": 1}
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "ftact"  # `trainer export`
TERMINAL = {st.value for st in s.RecoveryState if st.terminal}


@dataclass(frozen=True)
class DemoOptions:
    out: Path = Path("data/demo")
    runs: Path = Path("runs")
    checkpoint: Path | None = None
    seed: int = 4
    port: int = 8000
    router_port: int = 7447
    timeout_s: float = 420.0
    shipped: Path = SHIPPED  # models/ftact


def find_checkpoint(runs: Path, shipped: Path = SHIPPED) -> tuple[Path, dict] | None:
    """The best trained FTACT checkpoint under `runs` or shipped (see the module docstring)."""
    found = []
    candidates = [(i, i.parent / "checkpoints" / "last" / "pretrained_model")
                  for i in runs.glob("*/pnr_train.json")]  # fmt: skip
    candidates.append((shipped / "pnr_train.json", shipped))  # `trainer export` wrote it
    for info, ckpt in candidates:
        try:
            meta = json.loads(info.read_text())
        except (OSError, ValueError):
            continue
        if meta.get("variant") == "ftact" and (ckpt / "config.json").is_file():
            found.append((ckpt, meta))
    if not found:
        return None
    return max(
        found, key=lambda f: (PRESET_RANK.get(f[1].get("preset"), 0), f[1].get("finished", ""))
    )


def bootstrap_checkpoint(opts: DemoOptions, console: Console) -> Path:
    """One scripted episode -> ftact dataset at 32x32 -> tiny FTACT (about 2 minutes)."""
    from recorder.collect import collect
    from recorder.convert import ConvertOptions, convert
    from trainer.train import TrainRequest, train

    work = opts.out / "bootstrap"
    run = opts.runs / "demo-tiny"
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    if (ckpt / "config.json").is_file():
        return ckpt
    console.print("  1/3 one scripted teleop episode (lockstep sim, recorder on)")
    results = collect(1, "trained", work / "episodes", seed=opts.seed + 100)
    files = [Path(r.file) for r in results if r.file]
    if not files:
        raise RuntimeError(f"the bootstrap episode was not recorded (see {work}/episodes/logs)")
    console.print("  2/3 convert to a LeRobotDataset (ftact layout, 32x32 cameras)")
    ds = work / "ds_ftact"
    with _stderr_to(work / "convert.log"):  # the video encoder's own chatter
        report = convert(
            files, ConvertOptions(out=ds, layout="ftact", image_size=(32, 32), progress=False)
        )
    if not report.converted:
        raise RuntimeError(f"conversion failed: {[r.reason for r in report.files]}")
    console.print("  3/3 train FTACT, preset tiny (20 steps of lerobot-train)")
    log = (work / "train.log").open("w")
    with log:
        return train(
            TrainRequest(dataset=ds, variant="ftact", out=run, preset="tiny"),
            echo=lambda line: log.write(line + "\n"),
        )


@contextlib.contextmanager
def _stderr_to(path: Path):
    """Send file descriptor 2 (C libraries write there directly) to a file for a while."""
    sys.stderr.flush()
    saved = os.dup(2)
    with path.open("w") as f:
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def stack(opts: DemoOptions, checkpoint: Path) -> tuple[list[Service], str]:
    endpoint = f"tcp/127.0.0.1:{opts.router_port}"
    services = [
        router_service(endpoint),
        *embedded_stack(
            robots=1,
            port=opts.port,
            data=opts.out,
            checkpoint=str(checkpoint),
            clock="lockstep",
            scenario=opts.seed,
            console_port=None,  # the demo's operator is the scripted one
        ),
    ]
    return services, endpoint


def describe(ev: dict) -> str:
    kind = ev["kind"]
    stage = ev.get("stage") or ""
    ev_txt = ", ".join(f"{k}={_short(v)}" for k, v in list(ev.get("evidence", {}).items())[:5])
    text = f"{kind:<18} {stage:<6} {ev.get('message', '')}"
    return text + (f"  [{ev_txt}]" if ev_txt else "")


def _short(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)[:40]


def follow(base: str, rid: str, console: Console, timeout_s: float, token: str) -> None:
    """Print the recovery's events as the supervisor streams them (SSE)."""
    t0 = time.monotonic()
    url = f"{base}/v1/recoveries/{rid}/events"
    with httpx.stream("GET", url, timeout=timeout_s, headers=bearer(token)) as r:
        for line in r.iter_lines():
            if line.startswith("data: "):
                ev = json.loads(line[6:])
                console.print(f"  [dim]{time.monotonic() - t0:6.1f} s[/dim]  {describe(ev)}")
                if ev["kind"] == "finished":
                    return


def ground_truth(paths: list[Path]) -> dict | None:
    """The sim judge over the recorded SimTruth of the recovery and the intervention."""
    judge = StageJudge()
    result = None
    for path in paths:
        for rec in read_messages(path):
            if rec.key.endswith("sim/truth"):
                result = judge.update(s.decode(s.SimTruth, rec.data))
    return None if result is None else result.as_dict()


def run_demo(opts: DemoOptions, console: Console) -> int:
    t0 = time.monotonic()
    console.rule("[bold]Ghost PnR recovery demo")
    ckpt = opts.checkpoint
    if ckpt is None:
        best = find_checkpoint(opts.runs, opts.shipped)
        if best is not None:
            ckpt, meta = best
            console.print(
                f"checkpoint: {ckpt} (FTACT, preset {meta.get('preset')}, step "
                f"{meta.get('step')}, the best under {opts.runs}/ and models/)"
            )
        else:
            console.print(
                f"[yellow]no trained FTACT checkpoint under {opts.runs}/ or models/[/yellow] "
                "(train one: README, 'Make datasets and train'). Making a tiny one now so the "
                "whole path runs; a tiny policy cannot turn a bottle upright, so expect a "
                "detector to fail, the supervisor to escalate and the scripted operator to finish."
            )
            ckpt = bootstrap_checkpoint(opts, console)
    elif not (ckpt / "config.json").is_file():
        console.print(f"[red]{ckpt} is not a lerobot pretrained_model folder[/red]")
        return 2

    token = os.environ.get("PNR_API_TOKEN") or secrets.token_urlsafe(16)
    services, endpoint = stack(opts, ckpt)
    console.print(f"starting the stack on {endpoint} (logs: {opts.out}/logs)")
    launcher = Launcher(
        services,
        opts.out / "logs",
        env={"PNR_API_TOKEN": token, **stack_env(services, endpoint)},
        on_event=lambda name, text: console.print(f"  [dim]{name}: {text}[/dim]"),
    )
    episodes = opts.out / "episodes"
    before = set(episodes.glob("*.mcap"))
    base = f"http://127.0.0.1:{opts.port}"
    try:
        launcher.start(ready_timeout_s=180)
        wait_http(base, 30)
        wait_robot(base, "ghost-01", 30, token)
        r = httpx.post(
            f"{base}/v1/recoveries",
            json={"robot_id": "ghost-01", "case": "fallen_bottle", "checkpoint": str(ckpt)},
            headers=bearer(token),
            timeout=10,
        )
        if r.status_code != 202:
            console.print(f"[red]POST /v1/recoveries -> {r.status_code}: {r.text}[/red]")
            return 1
        rid = r.json()["id"]
        console.print(f"POST /v1/recoveries -> 202, recovery {rid}; its events:")
        follow(base, rid, console, opts.timeout_s, token)
        doc = httpx.get(f"{base}/v1/recoveries/{rid}", timeout=10, headers=bearer(token)).json()
        time.sleep(3.0)  # the judge wants the bottle standing 2 s; the recorder closes files
    finally:
        launcher.stop()
    files = sorted(set(episodes.glob("*.mcap")) - before)
    summary(doc, files, opts, console, time.monotonic() - t0)
    return 0 if doc["state"] in ("succeeded", "resolved_by_operator") else 1


def summary(doc: dict, files: list[Path], opts: DemoOptions, console: Console, wall: float):
    from recorder.align import EpisodeError
    from recorder.plot import plot_episode

    table = Table(title=f"recovery {doc['id']}")
    table.add_column("item")
    table.add_column("value", overflow="fold")
    table.add_row(
        "outcome",
        f"[bold]{doc['state']}[/bold]" + (f" ({doc['reason']})" if doc.get("reason") else ""),
    )
    table.add_row("checkpoint", str(doc.get("checkpoint")))
    created = doc["created_ns"]
    for stage, rec in doc.get("stages", {}).items():
        parts = [
            f"{k} at {rec[k + '_s']:.1f} s"
            for k in ("started", "confirmed", "failed")
            if rec.get(k + "_s") is not None
        ]
        table.add_row(f"stage {stage}", ", ".join(parts) or "-")
    esc = doc.get("escalation")
    if esc:
        ev = ", ".join(f"{k}={_short(v)}" for k, v in list(esc.get("evidence", {}).items())[:6])
        table.add_row(
            "escalation", f"stage {esc.get('stage')}: {esc.get('why')}" + (f" [{ev}]" if ev else "")
        )
    else:
        table.add_row("escalation", "none")
    if files:
        truth = ground_truth(files)
        if truth is not None:
            verdict = (
                "bottle standing"
                if truth.get("success")
                else f"not standing ({truth.get('failure') or 'stage not reached'})"
            )
            table.add_row("ground truth (sim judge)", verdict)
        recovery_file = next((f for f in files if doc["id"] in f.name), files[0])
        for f in files:
            table.add_row("MCAP", str(f))
        try:
            plot = plot_episode(recovery_file, opts.out / f"{doc['id']}-ft.png")
            table.add_row("F/T plot", str(plot))
        except (ValueError, OSError, EpisodeError) as err:  # e.g. no command was ever sent
            table.add_row("F/T plot", f"not drawn: {err}")
    else:
        table.add_row("MCAP", "none recorded (see the recorder's log)")
    table.add_row(
        "supervisor record", f"{opts.out}/supervisor.sqlite (GET /v1/recoveries/{doc['id']})"
    )
    table.add_row(
        "wall time",
        f"{wall:.0f} s (created {time.strftime('%H:%M:%S', time.localtime(created / 1e9))})",
    )
    console.print(table)


def wait_http(base: str, timeout_s: float) -> None:
    """Until the supervisor answers /readyz (TimeoutError otherwise)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise TimeoutError(f"supervisor not ready at {base}")


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def wait_robot(base: str, rid: str, timeout_s: float, token: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        robots = httpx.get(f"{base}/v1/robots", timeout=2, headers=bearer(token)).json()
        if any(r["robot_id"] == rid and r["alive"] and r.get("clock") for r in robots):
            return
        time.sleep(0.3)
    raise TimeoutError(f"robot {rid} not seen by the supervisor")
