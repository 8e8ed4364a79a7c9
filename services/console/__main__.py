"""`python -m services.console`: the operator console, a web page per operator, until
SIGINT/SIGTERM. Operators log in with NAME:TOKEN (deploy secrets --operator NAME)."""

from __future__ import annotations

import secrets
from pathlib import Path
from typing import Annotated

import typer

from services.fabric.cli import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    LogLevelOpt,
    ModeOpt,
    exit_within,
    setup_logging,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, add_completion=False)


@app.callback(invoke_without_command=True)
def main(
    robot_id: Annotated[
        list[str] | None, typer.Option("--robot-id", help="A robot to serve (repeat).")
    ] = None,
    port: Annotated[int | None, typer.Option(help="HTTP port (default 8100).")] = None,
    host: Annotated[str | None, typer.Option(help="Bind address (default 127.0.0.1).")] = None,
    operators_file: Annotated[
        Path | None, typer.Option(help="name:token lines, one per operator.")
    ] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Serve the console until SIGINT/SIGTERM."""
    import uvicorn

    from services.console.app import make_app
    from services.console.hub import RobotDesk
    from services.console.settings import ConsoleSettings
    from services.fabric import declare_alive, open_session
    from services.robot_model import RobotModel, ToolIK

    s = ConsoleSettings.load(
        config,
        robots=robot_id or None,
        port=port,
        host=host,
        operators_file=operators_file,
        log_level=log_level,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(s.log_level)
    tokens = s.operator_tokens()
    if not tokens:
        tokens = {"operator": secrets.token_urlsafe(12)}
        print(f"no operators configured; log in as operator:{tokens['operator']}", flush=True)
    z = open_session(s.zenoh)
    desks = {  # each robot's tool pose from its own description (robot/{rid}/description)
        rid: RobotDesk(z, rid, s, ToolIK(RobotModel.fetch(z, rid, timeout=60.0)).tool_pose)
        for rid in s.robots
    }
    token = declare_alive(z, "console", s.console_id)
    print(f"console ready on http://{s.host}:{s.port} for {', '.join(s.robots)}", flush=True)
    try:
        uvicorn.run(make_app(desks, tokens), host=s.host, port=s.port, log_level="warning")
    finally:
        exit_within(10.0)  # a Zenoh close can hang when the router went first
        for d in desks.values():
            d.close()
        token.undeclare()
        z.close()


if __name__ == "__main__":
    app()
