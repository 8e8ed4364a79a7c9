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
    exit_within,
    setup_logging,
    stop_on_sigterm,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)
STOP_DEADLINE_S = 20.0  # a stopped recorder finishes its files within this, or ends anyway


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

    def stop(*_) -> None:
        if not rec.stop_event.is_set():
            # finishing files gets this long; past it the process ends anyway (a file cut
            # short is readable up to its last flush, `recorder repair` mends its index):
            # a parent SIGKILLed under load must not leave a recorder draining its queue
            exit_within(STOP_DEADLINE_S)
        rec.stop_event.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    if hasattr(signal, "SIGXFSZ"):  # a file-size limit becomes an OSError, not a kill
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        files = rec.run(s.duration_s)
    finally:
        rec.stop()  # every file finished (again, if run() got that far) ...
        exit_within(10.0)  # ... so a Zenoh close that hangs may not keep the process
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
def foxglove(
    file: Annotated[Path, typer.Argument(help="A recorded episode.")],
    out: Annotated[Path | None, typer.Option(help="Default: FILE with .3d.mcap.")] = None,
    plot: Annotated[
        Path | None, typer.Option(help="Also draw the scene at mid-episode from /tf and /scene.")
    ] = None,
) -> None:
    """Copy an episode with what Foxglove's 3D panel needs: /tf (the robot's link frames
    from its joint states), /scene (robot shapes, table, bottles) and the robot
    description as an attachment."""
    from recorder.scene3d import add_3d, plot_3d

    if not file.is_file():
        raise typer.BadParameter(f"no such file: {file}")
    dst = out or file.with_suffix(".3d.mcap")
    if dst.exists():
        raise typer.BadParameter(f"{dst} exists; name another --out")
    counts = add_3d(file, dst)
    typer.echo(f"wrote {dst}: {counts['tf']} transforms, {counts['scene']} scene updates")
    if plot is not None:
        plot_3d(dst, plot)
        typer.echo(f"drew {plot}")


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
    mistake: Annotated[
        str | None,
        typer.Option(
            help="Failed demonstrations on purpose: miss, drop or shallow. Recoveries to "
            "learn from (convert with --from-mark): deep comes down into the table, short "
            "stops a press before the bottle has turned, nearly stops it 25-45 deg short of "
            "upright; each marks that moment and "
            "recovers from it."
        ),
    ] = None,
    variation: Annotated[
        str,
        typer.Option(
            help="store: table height/edge, bottle fill/friction and camera calibration vary "
            "per scenario (sim_robot/variation.py); none: the nominal scenes of earlier data."
        ),
    ] = "store",
    resume: Annotated[
        bool,
        typer.Option(
            help="Keep the whole episodes --out already holds of these seeds and record only "
            "the rest (unfinished files move to OUT/unfinished)."
        ),
    ] = False,
    edge_error: Annotated[
        float,
        typer.Option(
            help="mm: the operator's eyes place the table's edge up to this far off (drawn "
            "per episode), and the press finds the rest by feel: its depth then varies "
            "with where the hand meets the edge. 0: the true edge."
        ),
    ] = 0.0,
    press_from: Annotated[
        float,
        typer.Option(
            help="mm before the (seen) table edge where the press meets the table. The "
            "demonstrator stands the bottle from about 20-40 mm; 35 is every earlier dataset's."
        ),
    ] = 35.0,
) -> None:
    """Run N scripted episodes against the simulated robot with the recorder on."""
    from recorder.collect import collect as do_collect
    from recorder.collect import print_summary

    if split not in ("trained", "untrained"):
        raise typer.BadParameter("--split must be trained or untrained")
    if variation not in ("store", "none"):
        raise typer.BadParameter("--variation must be store or none")
    if not 0.0 <= edge_error <= 30.0:
        raise typer.BadParameter("--edge-error must be 0-30 mm")
    if not 15.0 <= press_from <= 50.0:
        raise typer.BadParameter("--press-from must be 15-50 mm")
    setup_logging("warning")
    stop_on_sigterm()  # a kill stops the stack it started too
    try:
        results = do_collect(
            episodes,
            split,
            out,
            seed,
            clock,
            cameras,
            connect,
            mistake=mistake,
            variation=variation,
            resume=resume,
            edge_error_mm=edge_error,
            press_from_mm=press_from,
        )
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    except KeyboardInterrupt:
        typer.echo(f"recorder collect: interrupted; the finished episodes are in {out}")
        exit_within(10.0)  # its stack is stopped and its files are closed: nothing to lose
        raise typer.Exit(130) from None
    print_summary(results)


@app.command()
def convert(
    episodes: Annotated[list[Path], typer.Argument(help="Episode MCAP files.")],
    out: Annotated[Path, typer.Option(help="Dataset folder (created, or appended to).")],
    repo_id: Annotated[str, typer.Option(help="Dataset name, e.g. local/pnr.")] = "local/pnr",
    layout: Annotated[
        str, typer.Option(help="ftact (joints+F/T state), act (joints only) or ftact_env.")
    ] = "ftact",
    image_size: Annotated[
        str, typer.Option(help="HxW of both cameras; 480x640 is the paper's.")
    ] = "480x640",
    max_gap_ms: Annotated[
        float, typer.Option(help="Skip an episode when a stream is silent longer than this.")
    ] = 250.0,
    codec: Annotated[str, typer.Option(help="Video codec: h264, hevc or libsvtav1.")] = "h264",
    crf: Annotated[int, typer.Option(help="Video quality (lower is better, larger).")] = 23,
    gop: Annotated[int, typer.Option(help="Keyframe interval (2: fast random access).")] = 2,
    robot_id: RobotIdOpt = None,
    checkpoint_every: Annotated[
        int,
        typer.Option(min=1, help="Finalize the dataset every N episodes: a kill loses at most N."),
    ] = 20,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
    from_mark: Annotated[
        bool,
        typer.Option(
            "--from-mark",
            help="Start an episode the operator marked (menu) at its first mark: what came "
            "before is a mistake made on purpose (collect --mistake deep or short).",
        ),
    ] = False,
) -> None:
    """Convert MCAP episodes to a LeRobotDataset v3.0 at 50 fps (zero-order hold).

    Appends to an existing dataset; files already in it (same sha256) are skipped,
    so rerunning an interrupted conversion resumes it without duplicates. Even after a
    SIGKILL it resumes from the last checkpoint (every --checkpoint-every episodes).
    """
    from recorder.convert import ConvertOptions, print_report
    from recorder.convert import convert as do_convert
    from recorder.dataset_format import LAYOUTS, parse_image_size

    if layout not in LAYOUTS:
        raise typer.BadParameter(f"--layout must be one of {', '.join(LAYOUTS)}")
    if codec not in ("h264", "hevc", "libsvtav1"):
        raise typer.BadParameter("--codec must be h264, hevc or libsvtav1")
    try:
        size = parse_image_size(image_size)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    setup_logging("warning")
    opts = ConvertOptions(
        out=out,
        repo_id=repo_id,
        layout=layout,
        image_size=size,
        max_gap_ms=max_gap_ms,
        vcodec=codec,
        crf=crf,
        gop=gop,
        robot_id=robot_id,
        progress=progress,
        checkpoint_every=checkpoint_every,
        from_mark=from_mark,
    )
    try:
        report = do_convert(episodes, opts)
    except ValueError as err:  # an existing folder that does not fit this conversion
        typer.echo(f"recorder convert: {err}", err=True)
        raise typer.Exit(2) from None
    print_report(report)
    if report.interrupted:
        raise typer.Exit(130)
    if (
        report.skipped
        and not report.converted
        and not any(r.status == "already" for r in report.results)
    ):
        raise typer.Exit(1)


@app.command()
def relayout(
    dataset: Annotated[
        Path, typer.Argument(help="A dataset `recorder convert` wrote, layout ftact.")
    ],
    out: Annotated[Path, typer.Option(help="New dataset folder (must not exist).")],
    layout: Annotated[str, typer.Option(help="act (joints only) or ftact_env.")] = "act",
) -> None:
    """Derive the act or ftact_env layout from an ftact dataset without reconverting.

    The same frames, videos (hard-linked), statistics and episode records a conversion of
    the same MCAPs in that layout would write, in seconds instead of hours; later
    `recorder convert --layout LAYOUT --out OUT` runs append to it as usual.
    """
    from recorder.relayout import relayout as do_relayout

    try:
        typer.echo(do_relayout(dataset, out, layout))
    except ValueError as err:
        typer.echo(f"recorder relayout: {err}", err=True)
        raise typer.Exit(2) from None


@app.command()
def plot(
    episode: Path,
    out: Annotated[Path, typer.Option(help="PNG file to write.")] = Path("ft.png"),
    all_axes: Annotated[bool, typer.Option("--all-axes", help="Plot all six axes.")] = False,
) -> None:
    """F/T analysis plot: force x, torque y and z with the stage phases shaded."""
    from recorder.align import EpisodeError
    from recorder.plot import plot_episode

    if not episode.is_file():
        raise typer.BadParameter(f"no such file: {episode}")
    try:
        typer.echo(plot_episode(episode, out, all_axes))
    except EpisodeError as err:
        typer.echo(f"cannot plot {episode}: {err}", err=True)
        raise typer.Exit(1) from None


if __name__ == "__main__":
    app()
