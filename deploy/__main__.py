"""`python -m deploy`: the embedded Zenoh router, the local launcher and the demo."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from services.fabric.cli import ConfigOpt, ConnectOpt, ListenOpt, setup_logging, zenoh_overrides

DEMO_OUT = Path("data/demo")
app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command()
def router(
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    router_id: str = typer.Option("router", help="Id in the liveliness token alive/router/ID."),
    config: ConfigOpt = None,
) -> None:
    """Run a Zenoh router (default tcp/127.0.0.1:7447) until Ctrl-C."""
    from deploy.router import run_router
    from deploy.settings import DeploySettings

    s = DeploySettings.load(config, **zenoh_overrides(connect, listen, "router"))
    setup_logging(s.log_level)
    run_router(s.zenoh, router_id)


@app.command()
def up(
    robots: int = typer.Option(1, help="Number of simulated robots."),
    port: int = typer.Option(8000, help="Supervisor REST port."),
) -> None:
    """Start the embedded stack as supervised child processes (not built yet: issue 8)."""
    typer.echo("deploy up: not built yet (issue 8); `python -m deploy router` runs the router")
    raise typer.Exit(2)


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Folder for the demo's episode files.")] = DEMO_OUT,
    seed: Annotated[int, typer.Option(help="Scenario seed.")] = 0,
) -> None:
    """The main job: the embedded stack and one recorded PnR (the recovery lands later)."""
    from deploy.demo import run_demo

    setup_logging("warning")
    sys.exit(run_demo(out, seed, Console()))


if __name__ == "__main__":
    app()
