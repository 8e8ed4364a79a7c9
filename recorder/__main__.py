"""`python -m recorder`: record sessions to MCAP; inspect, repair, replay and collect them."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from services.fabric.cli import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    ModeOpt,
    RobotIdOpt,
    setup_logging,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command()
def record(
    out: Annotated[Path | None, typer.Option(help="Folder for the episode files.")] = None,
    duration: Annotated[
        float | None, typer.Option(help="Record one episode of this many seconds, then exit.")
    ] = None,
    robot_id: RobotIdOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Record every key of a robot, one MCAP file per episode, until Ctrl-C."""
    from recorder.record import Recorder
    from recorder.settings import RecorderSettings

    s = RecorderSettings.load(  # None means "not given": load() skips it
        config,
        out=out,
        robot_id=robot_id,
        duration_s=duration,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(s.log_level)
    rec = Recorder(s)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: rec.stop_event.set())
    if hasattr(signal, "SIGXFSZ"):  # a file-size limit becomes an OSError, not a kill
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        files = rec.run(s.duration_s)
    finally:
        rec.close()
    for f in files:
        print(f)
    if rec.failed:
        print(f"recorder: {rec.failed}", file=sys.stderr)
        raise typer.Exit(1)


@app.command("inspect")
def inspect_cmd(file: Path) -> None:
    """Print topics, counts, rates, gaps, drops and metadata of an episode file."""
    from recorder.inspect_file import print_report

    if not file.is_file():
        raise typer.BadParameter(f"no such file: {file}")
    try:
        print_report(file)
    except Exception as err:  # noqa: BLE001 - a truncated file: say what to do
        typer.echo(f"cannot read {file}: {err}. Try: python -m recorder repair {file}", err=True)
        raise typer.Exit(1) from None


@app.command()
def repair(
    file: Path,
    out: Annotated[
        Path | None, typer.Option(help="Output file (default FILE.repaired.mcap).")
    ] = None,
) -> None:
    """Rewrite a truncated MCAP (crash, disk full) into a valid file."""
    from recorder.repair import repair as do_repair

    if not file.is_file():
        raise typer.BadParameter(f"no such file: {file}")
    path, kept, status = do_repair(file, out)
    typer.echo(f"{path}: {kept} messages kept (input {status})")


@app.command()
def play(
    file: Path,
    rate: Annotated[float, typer.Option(help="Playback speed factor.")] = 1.0,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
) -> None:
    """Republish an episode on its original keys with its original timing."""
    from recorder.play import play as do_play
    from services.fabric import ZenohSettings

    if not file.is_file():
        raise typer.BadParameter(f"no such file: {file}")
    if rate <= 0:
        raise typer.BadParameter("--rate must be > 0")
    z = ZenohSettings(**zenoh_overrides(connect, listen, mode).get("zenoh", {}))
    n = do_play(file, z, rate)
    typer.echo(f"played {n} messages from {file}")


@app.command()
def collect(
    episodes: Annotated[int, typer.Option(help="Number of episodes.")] = 10,
    split: Annotated[str, typer.Option(help="trained or untrained scenarios.")] = "trained",
    out: Annotated[Path, typer.Option(help="Folder for episode files.")] = Path("data/episodes"),
    seed: Annotated[int, typer.Option(help="First scenario seed (then seed+1, ...).")] = 0,
    clock: Annotated[str, typer.Option(help="lockstep (default) or realtime.")] = "lockstep",
    cameras: Annotated[bool, typer.Option("--cameras/--no-cameras")] = True,
    connect: Annotated[
        str | None, typer.Option(help="Use a running stack at this router endpoint.")
    ] = None,
) -> None:
    """Run N scripted episodes against the simulated robot with the recorder on."""
    from recorder.collect import collect as do_collect
    from recorder.collect import print_summary

    if split not in ("trained", "untrained"):
        raise typer.BadParameter("--split must be trained or untrained")
    setup_logging("warning")
    results = do_collect(episodes, split, out, seed, clock, cameras, connect)
    print_summary(results)


@app.command()
def convert() -> None:
    """MCAP episodes to LeRobotDataset (not built yet: issue 5)."""
    typer.echo("recorder convert: not built yet (issue 5)", err=True)
    raise typer.Exit(2)


@app.command()
def plot() -> None:
    """F/T analysis plot of an episode (not built yet: issue 5)."""
    typer.echo("recorder plot: not built yet (issue 5)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
