"""`python -m recorder`: records sessions to MCAP; inspects, repairs, replays and converts them to
LeRobotDataset.

Not built yet (issues 4 and 5): every command answers --help and exits 2.
"""

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("record")
def record_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder record: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("inspect")
def inspect_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder inspect: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("repair")
def repair_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder repair: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("play")
def play_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder play: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("collect")
def collect_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder collect: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("convert")
def convert_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder convert: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


@app.command("plot")
def plot_cmd() -> None:
    """Not built yet (issues 4 and 5)."""
    typer.echo("recorder plot: not built yet (issues 4 and 5)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
