"""`python -m services.policy_server`: runs FTACT/ACT checkpoints against live observations and
streams joint commands (start and stop them through `policy/{rid}/run`)."""

from __future__ import annotations

from typing import Annotated

import typer

from services.fabric.cli import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    LogLevelOpt,
    ModeOpt,
    serve,
    setup_logging,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, add_completion=False)


@app.callback(invoke_without_command=True)
def main(
    server_id: Annotated[str | None, typer.Option(help="Liveliness id of this server.")] = None,
    device: Annotated[
        str | None, typer.Option(help="cuda or cpu (default: cuda if present).")
    ] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Serve policies until SIGINT/SIGTERM."""
    from services.policy_server.server import PolicyServer
    from services.policy_server.settings import PolicyServerSettings

    s = PolicyServerSettings.load(
        config,
        server_id=server_id,
        device=device,
        log_level=log_level,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(s.log_level)
    serve(PolicyServer(s))


if __name__ == "__main__":
    app()
