"""`python -m services.teleop`: the VR teleop bridge (VR pose + buttons -> IK -> joint commands).

With --scripted, the scripted operator runs beside it on standby for handovers.
"""

from __future__ import annotations

import signal
import threading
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
    log_level: Annotated[str | None, typer.Option(help="debug, info, warning, error.")] = None,
) -> None:
    """Run the teleop bridge until SIGINT/SIGTERM."""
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
    op = None
    if s.scripted:
        from services.teleop.scripted import ScriptedOperator

        op = ScriptedOperator(s, bridge.z, bridge.robot)
        threading.Thread(target=op.standby, daemon=True).start()

    def stop(*_):
        bridge.stop_event.set()
        if op is not None:
            op.stop_event.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        bridge.run()
    finally:
        exit_within(10.0)  # a Zenoh close can hang when the router went first
        if op is not None:
            op.close()
        bridge.close()


if __name__ == "__main__":
    app()
