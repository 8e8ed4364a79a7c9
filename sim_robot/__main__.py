"""`python -m sim_robot`: the MuJoCo stand-in for the Ghost robot: same keys, rates and units as
the hardware.

Not built yet (issue 3): every command answers --help and exits 2.
"""

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("run")
def run_cmd() -> None:
    """Not built yet (issue 3)."""
    typer.echo("sim_robot run: not built yet (issue 3)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
