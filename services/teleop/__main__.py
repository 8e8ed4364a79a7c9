"""`python -m services.teleop`: vR teleop bridge: controller pose and buttons -> IK -> joint
commands.

Not built yet (issue 4): every command answers --help and exits 2.
"""

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("run")
def run_cmd() -> None:
    """Not built yet (issue 4)."""
    typer.echo("services.teleop run: not built yet (issue 4)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
