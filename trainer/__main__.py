"""`python -m trainer`: trains FTACT and the ACT baseline with lerobot and evaluates them in
simulation.

`train` is built; `eval` and `table` are not yet (they need the policy server).
"""

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(help=__doc__, no_args_is_help=True, add_completion=False)


@app.command("train")
def train_cmd(
    dataset: Annotated[Path, typer.Option(help="Dataset folder from `recorder convert`.")],
    variant: Annotated[str, typer.Option(help="ftact (needs an ftact dataset) or act.")],
    out: Annotated[Path, typer.Option(help="Run folder: checkpoints, loss.csv, loss.png.")],
    preset: Annotated[str, typer.Option(help="paper, small or tiny.")] = "small",
    repo_id: Annotated[str, typer.Option(help="The dataset's repo id.")] = "local/pnr",
    steps: Annotated[int | None, typer.Option(help="Override the preset's steps.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Override the batch size.")] = None,
    device: Annotated[
        str | None, typer.Option(help="cuda, cpu (default: cuda if present).")
    ] = None,
    imagenet: Annotated[
        bool, typer.Option("--imagenet", help="ImageNet ResNet18 weights (local cache only).")
    ] = False,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out.")] = False,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 1000,
) -> None:
    """Train FTACT or the ACT baseline with stock lerobot-train and a preset."""
    from trainer.train import TrainError, TrainRequest, train

    if not dataset.is_dir():
        raise typer.BadParameter(f"no such dataset folder: {dataset}")
    req = TrainRequest(
        dataset=dataset,
        variant=variant,
        preset=preset,
        out=out,
        repo_id=repo_id,
        steps=steps,
        batch_size=batch_size,
        device=device,
        imagenet=imagenet,
        resume=resume,
        seed=seed,
    )
    try:
        ckpt = train(req)
    except TrainError as err:
        typer.echo(f"trainer train: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"checkpoint: {ckpt}")
    typer.echo(f"loss curve: {out / 'loss.png'}")


@app.command("eval")
def eval_cmd() -> None:
    """Evaluate a checkpoint in lockstep simulation (not built yet: issue 6)."""
    typer.echo("trainer eval: not built yet (issue 6)", err=True)
    raise typer.Exit(2)


@app.command("table")
def table_cmd() -> None:
    """Regenerate docs/RESULTS.md (not built yet: issue 6)."""
    typer.echo("trainer table: not built yet (issue 6)", err=True)
    raise typer.Exit(2)


if __name__ == "__main__":
    app()
