"""`python -m services.supervisor`: rEST API that runs a PnR recovery, watches stage detectors and
escalates to a human.

Not built yet (issue 7): every command answers --help and exits 2.
"""

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("run")
def run_cmd() -> None:
    """Not built yet (issue 7)."""
    typer.echo("services.supervisor run: not built yet (issue 7)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
