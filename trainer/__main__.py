"""`python -m trainer`: trains FTACT and the ACT baseline with lerobot and evaluates them in
simulation.

Not built yet (issue 6): every command answers --help and exits 2.
"""

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("train")
def train_cmd() -> None:
    """Not built yet (issue 6)."""
    typer.echo("trainer train: not built yet (issue 6)", err=True)
    raise typer.Exit(2)


@app.command("eval")
def eval_cmd() -> None:
    """Not built yet (issue 6)."""
    typer.echo("trainer eval: not built yet (issue 6)", err=True)
    raise typer.Exit(2)


@app.command("table")
def table_cmd() -> None:
    """Not built yet (issue 6)."""
    typer.echo("trainer table: not built yet (issue 6)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
