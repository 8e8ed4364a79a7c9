"""`python -m services.teleop`: the VR teleop bridge (VR pose + buttons -> IK -> joint commands).

With --scripted, the scripted operator runs beside it on standby for handovers.
"""

from __future__ import annotations

import threading
from typing import Annotated

import typer

from services.fabric.cli import (
    ConfigOpt,
    ConnectOpt,
    ListenOpt,
    LogLevelOpt,
    ModeOpt,
    RobotIdOpt,
    die_outright_with_parent,
    serve,
    setup_logging,
    zenoh_overrides,
)

app = typer.Typer(help=__doc__, add_completion=False)


@app.callback(invoke_without_command=True)
def main(
    robot_id: RobotIdOpt = None,
    scripted: Annotated[
        bool, typer.Option("--scripted", help="Run the scripted operator on standby too.")
    ] = False,
    operator: Annotated[str | None, typer.Option(help="Operator id in sessions.")] = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    mode: ModeOpt = None,
    config: ConfigOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Run the teleop bridge until SIGINT/SIGTERM."""
    # nothing to save: the recorder closes a session's file itself when the stack goes
    die_outright_with_parent()
    from services.teleop.bridge import TeleopBridge
    from services.teleop.settings import TeleopSettings

    s = TeleopSettings.load(  # None means "not given": load() skips it
        config,
        robot_id=robot_id,
        operator=operator,
        log_level=log_level,
        scripted=True if scripted else None,
        **zenoh_overrides(connect, listen, mode),
    )
    setup_logging(s.log_level)
    bridge = TeleopBridge(s)
    if not s.scripted:
        serve(bridge)
        return
    from services.teleop.scripted import ScriptedOperator

    op = ScriptedOperator(s, bridge.z, bridge.robot)
    threading.Thread(target=op.standby, daemon=True).start()
    serve(bridge, op)


if __name__ == "__main__":
    app()
