"""`python -m deploy`: the embedded Zenoh router, the local launcher and the demo."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from services.fabric.cli import ConfigOpt, ConnectOpt, ListenOpt, setup_logging, zenoh_overrides

DEMO_OUT = Path("data/demo")
RobotsOpt = Annotated[
    list[str] | None,
    typer.Option("--robot", help="A robot of the store (repeat; default ghost-01)."),
]
app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command()
def acl(
    out: Annotated[Path, typer.Option(help="The router config to write.")] = Path(
        "deploy/zenoh/router.json5"
    ),
    matrix: Annotated[
        bool, typer.Option("--matrix", help="Print the identity matrix (Markdown) instead.")
    ] = False,
    robot: RobotsOpt = None,
) -> None:
    """Write the store router's config with its deny-by-default access control, and the
    identity matrix in docs/ARCHITECTURE.md, both from the identity table in deploy/acl.py."""
    from deploy.acl import (
        DEFAULT_ROBOTS,
        DOCS_ARCHITECTURE,
        matrix_markdown,
        router_conf,
        write_matrix_into,
    )

    if matrix:
        typer.echo(matrix_markdown())
        return
    robots = tuple(robot) if robot else DEFAULT_ROBOTS
    try:
        out.write_text(router_conf(robots))
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    write_matrix_into(DOCS_ARCHITECTURE)
    typer.echo(f"wrote {out} (robots {', '.join(robots)}) and the matrix in {DOCS_ARCHITECTURE}")


@app.command()
def robots(
    robot_ids: Annotated[list[str], typer.Argument(help="The store's other robots' ids.")],
    out: Annotated[Path, typer.Option(help="The compose override to write.")] = Path(
        "deploy/docker-compose.robots.yml"
    ),
) -> None:
    """Write a compose override with sim robot, recorder and teleop services for more
    robots, each with its own Zenoh users (pair with `deploy secrets` and `deploy acl`
    given the same --robot list)."""
    from deploy.compose import override_yaml

    try:
        out.write_text(override_yaml(robot_ids))
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    typer.echo(f"wrote {out}: {3 * len(robot_ids)} services for {', '.join(robot_ids)}")


@app.command()
def view(
    robot_id: Annotated[str, typer.Option(help="The robot to show.")] = "ghost-01",
    port: Annotated[int, typer.Option(help="Foxglove WebSocket port.")] = 8765,
    host: Annotated[str, typer.Option(help="Bind address.")] = "127.0.0.1",
    connect: ConnectOpt = None,
    config: ConfigOpt = None,
) -> None:
    """Serve a robot live to Foxglove (its WebSocket protocol): every robot key, /tf and
    /scene. In Foxglove: Open connection, Foxglove WebSocket, ws://HOST:PORT."""
    import signal
    import threading

    from deploy.settings import DeploySettings
    from deploy.view import LiveView
    from services.fabric import open_session

    s = DeploySettings.load(config, **zenoh_overrides(connect, None, None))
    setup_logging(s.log_level)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    z = open_session(s.zenoh)
    live = LiveView(z, robot_id, host, port)
    print(f"view ready on ws://{host}:{live.port} for {robot_id}", flush=True)
    try:
        stop.wait()
    finally:
        live.close()
        z.close()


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
    robots: Annotated[int, typer.Option(min=1, max=9, help="Number of simulated robots.")] = 1,
    port: Annotated[int, typer.Option(help="Supervisor REST port.")] = 8000,
    router_port: Annotated[int, typer.Option(help="Zenoh router port on loopback.")] = 7447,
    clock: Annotated[str, typer.Option(help="realtime (hardware-like) or lockstep.")] = "realtime",
    data: Annotated[Path, typer.Option(help="Episodes, logs and the supervisor's records.")] = Path(
        "data"
    ),
    checkpoint: Annotated[
        Path | None,
        typer.Option(help="Default FTACT checkpoint (else the best under runs/ or models/ftact)."),
    ] = None,
    cameras: Annotated[bool, typer.Option("--cameras/--no-cameras")] = True,
    console_port: Annotated[int, typer.Option(help="Operator console port.")] = 8100,
    handover: Annotated[
        str, typer.Option(help="Who takes escalations: scripted (the stand-in) or console.")
    ] = "scripted",
) -> None:
    """Start the embedded stack as supervised child processes until Ctrl-C.

    Router, sim robot(s), recorder and teleop bridge per robot (with the scripted
    operator on standby unless --handover console), one policy server, the supervisor
    and the operator console. A crashed child restarts with backoff.
    """
    import os
    import secrets
    import signal
    import threading

    from deploy.demo import find_checkpoint
    from deploy.launcher import Launcher
    from deploy.stack import embedded_stack, router_service, stack_env

    if clock not in ("realtime", "lockstep"):
        raise typer.BadParameter("clock must be realtime or lockstep")
    if handover not in ("scripted", "console"):
        raise typer.BadParameter("handover must be scripted or console")
    logins = data / "operators.txt"
    if not logins.exists():  # one console login for this machine, kept for the next run
        from deploy.secrets import write_operators

        data.mkdir(parents=True, exist_ok=True)
        write_operators(logins, ("operator",))
    console = Console()
    if checkpoint is None and (best := find_checkpoint(Path("runs"))) is not None:
        checkpoint = best[0]
    endpoint = f"tcp/127.0.0.1:{router_port}"
    services = [
        router_service(endpoint),
        *embedded_stack(
            robots,
            port,
            data,
            str(checkpoint) if checkpoint else None,
            clock,
            cameras=cameras,
            console_port=console_port,
            handover=handover,
        ),
    ]
    token = os.environ.get("PNR_API_TOKEN") or secrets.token_urlsafe(16)
    launcher = Launcher(
        services,
        data / "logs",
        env={"PNR_API_TOKEN": token, **stack_env(services, endpoint)},
        on_event=lambda name, text: console.print(
            f"[dim]{time.strftime('%H:%M:%S')}[/dim] {name}: {text}"
        ),
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    launcher.start(wait=False)
    try:
        launcher.wait_ready(180)
        console.print(
            f"[bold green]stack up[/bold green]: Zenoh {endpoint}, REST http://127.0.0.1:{port}/docs"
        )
        console.print(
            f"operator console: http://127.0.0.1:{console_port}/ (logins in {logins}; "
            f"handovers go to the {handover} operator)"
        )
        if not os.environ.get("PNR_API_TOKEN"):
            console.print(f"API token (PNR_API_TOKEN was unset): {token}")
        console.print(
            "default checkpoint: "
            + (
                str(checkpoint)
                if checkpoint
                else "none (POST /v1/recoveries must name one; train one, see README)"
            )
        )
        console.print(f"logs: {data / 'logs'}; Ctrl-C stops everything")
    except TimeoutError as err:
        console.print(f"[red]{err}[/red]")
        stop.set()
    stop.wait()
    console.print("stopping ...")
    codes = launcher.stop()
    bad = {k: v for k, v in codes.items() if v not in (0, None, -15)}
    console.print("stopped" + (f"; unclean exits: {bad}" if bad else " cleanly"))


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Episodes, logs, plots and records.")] = DEMO_OUT,
    checkpoint: Annotated[
        Path | None,
        typer.Option(help="FTACT pretrained_model folder (else the best under runs/ or shipped)."),
    ] = None,
    runs: Annotated[Path, typer.Option(help="Where trained runs are looked for.")] = Path("runs"),
    shipped: Annotated[
        Path | None,
        typer.Option(help="Shipped FTACT model folder (trainer export; default models/ftact)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Scenario seed of the fallen bottle.")] = 4,
    port: Annotated[int, typer.Option(help="Supervisor REST port.")] = 8000,
    router_port: Annotated[int, typer.Option(help="Zenoh router port on loopback.")] = 7447,
) -> None:
    """The main job: the embedded stack, a REST-triggered PnR recovery, live stages, a summary."""
    from deploy.demo import SHIPPED, DemoOptions, run_demo

    setup_logging("warning")
    opts = DemoOptions(out, runs, checkpoint, seed, port, router_port, shipped=shipped or SHIPPED)
    sys.exit(run_demo(opts, Console()))


@app.command("secrets")
def secrets_cmd(
    out: Annotated[
        Path, typer.Option(help="Folder for the CA, certificates and passwords.")
    ] = Path("deploy/secrets"),
    host: Annotated[
        list[str] | None, typer.Option(help="Router host names (default localhost, zenoh).")
    ] = None,
    robot: RobotsOpt = None,
    operator: Annotated[
        list[str] | None,
        typer.Option("--operator", help="A console operator's login name (repeat)."),
    ] = None,
) -> None:
    """Make the store router's TLS certificates, one Zenoh password per service (per
    robot for the robot's own processes) and a console login per operator."""
    from deploy.acl import DEFAULT_ROBOTS
    from deploy.secrets import DEFAULT_HOSTS, make_secrets

    try:
        users = make_secrets(
            out,
            tuple(host) if host else DEFAULT_HOSTS,
            robots=tuple(robot or DEFAULT_ROBOTS),
            operators=tuple(operator or ("operator",)),
        )
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    typer.echo(
        f"wrote {out}: ca.pem, router.pem/key, users.txt ({len(users)} users), "
        "operators.txt, compose.env"
    )


@app.command()
def health(
    kind: Annotated[str, typer.Argument(help="Liveliness kind: sim_robot, recorder, teleop, ...")],
    id: Annotated[str, typer.Argument(help="Liveliness id, e.g. ghost-01.")],
    settings_of: Annotated[
        str, typer.Option(help="Use this module's Zenoh settings (its PNR_..._ZENOH__ env).")
    ] = "deploy",
    timeout: Annotated[float, typer.Option(help="Seconds to wait for the token.")] = 5.0,
) -> None:
    """Exit 0 when alive/KIND/ID is declared (a container health check)."""
    from deploy.health import is_alive

    ok = is_alive(kind, id, settings_of, timeout)
    typer.echo(f"alive/{kind}/{id}: {'alive' if ok else 'not seen'}")
    raise typer.Exit(0 if ok else 1)


if __name__ == "__main__":
    app()
