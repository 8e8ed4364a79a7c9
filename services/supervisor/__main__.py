"""`python -m services.supervisor`: REST API that runs a PnR recovery, watches stage detectors and
escalates to a human."""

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
    port: Annotated[int | None, typer.Option(help="REST port (default 8000).")] = None,
    host: Annotated[str | None, typer.Option(help="Bind address (default 127.0.0.1).")] = None,
    db: Annotated[Path | None, typer.Option(help="SQLite file of recovery records.")] = None,
    checkpoint: Annotated[
        str | None, typer.Option(help="Default FTACT checkpoint for recoveries.")
    ] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Serve the REST API until SIGINT/SIGTERM."""
    import uvicorn

    from services.supervisor.app import create_app
    from services.supervisor.core import Supervisor
    from services.supervisor.settings import SupervisorSettings

    s = SupervisorSettings.load(
        config,
        port=port,
        host=host,
        db_path=db,
        checkpoint=checkpoint,
        log_level=log_level,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(s.log_level)
    token = s.api_token
    if not token:
        token = secrets.token_urlsafe(24)
        print(f"PNR_API_TOKEN not set; this run's token: {token}", flush=True)
    sup = Supervisor(s)
    sup.start()
    print(f"supervisor ready on http://{s.host}:{s.port}", flush=True)
    try:
        app = create_app(sup, token, s.api_read_token)
        uvicorn.run(app, host=s.host, port=s.port, log_level=s.log_level)
    finally:
        exit_within(10.0)  # a Zenoh close can hang when the router went first
        sup.close()


if __name__ == "__main__":
    app()
