"""`python -m sim_robot`: the MuJoCo stand-in for the Ghost robot (same keys, rates, units)."""

from __future__ import annotations

from typing import Annotated

import typer

from services.fabric.cli import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    LogLevelOpt,
    ModeOpt,
    RobotIdOpt,
    serve,
    setup_logging,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, add_completion=False)


@app.callback(invoke_without_command=True)
def main(
    robot_id: RobotIdOpt = None,
    clock: Annotated[
        str | None, typer.Option(help="realtime (wall clock) or lockstep (sim time).")
    ] = None,
    scenario: Annotated[int | None, typer.Option(help="Scenario seed loaded at start.")] = None,
    split: Annotated[str | None, typer.Option(help="trained or untrained.")] = None,
    variation: Annotated[
        str | None, typer.Option(help="store (table, bottle, camera variation) or none.")
    ] = None,
    cameras: Annotated[
        bool | None, typer.Option("--cameras/--no-cameras", help="Render and publish cameras.")
    ] = None,
    lockstep_images: Annotated[
        str | None,
        typer.Option(help="lockstep: render all camera samples, or only those the owner wants."),
    ] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Run the simulated robot until SIGINT/SIGTERM."""
    from sim_robot.node import RobotNode
    from sim_robot.settings import SimRobotSettings

    settings = SimRobotSettings.load(  # None means "not given": load() skips it
        config,
        robot_id=robot_id,
        clock=clock,
        scenario_seed=scenario,
        split=split,
        variation=variation,
        cameras=cameras,
        lockstep_images=lockstep_images,
        log_level=log_level,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(settings.log_level)
    serve(RobotNode(settings))


if __name__ == "__main__":
    app()
