"""`python -m deploy`: the embedded Zenoh router, the local launcher and the demo."""

from __future__ import annotations

import sys

import typer
from rich.console import Console

from services.fabric.cli import ConfigOpt, ConnectOpt, ListenOpt, setup_logging, zenoh_overrides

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
    endpoint: str = typer.Option("tcp/127.0.0.1:7447", help="Router endpoint to use."),
) -> None:
    """The main job. For now: router + typed round trip through it, and what is pending."""
    from deploy.skeleton import print_report, run_skeleton

    setup_logging("warning")
    console = Console()
    console.print("[bold]PnR embedded stack demo[/bold] (skeleton: the PnR recovery lands later)")
    report = run_skeleton(endpoint)
    print_report(report, console)
    if report.round_trips == 0:
        console.print("[red]no message made it through the router[/red]")
        sys.exit(1)


if __name__ == "__main__":
    app()
