"""`python -m trainer`: trains FTACT and the ACT baseline with lerobot and evaluates them in
simulation.

train (stock lerobot-train with a preset), eval (lockstep sim through the policy
server, judged by sim truth), probe (what a checkpoint relies on, offline), table
(docs/RESULTS.md from stored evaluations).
"""

import json
import signal
from pathlib import Path
from typing import Annotated

import typer

from services.fabric.cli import raise_interrupt, setup_logging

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
    log_freq: Annotated[int | None, typer.Option(help="Override the log interval.")] = None,
    device: Annotated[
        str | None, typer.Option(help="cuda, cpu (default: cuda if present).")
    ] = None,
    amp: Annotated[
        str, typer.Option(help="Mixed precision: auto (CUDA, or a CPU with AMX bf16), on, off.")
    ] = "auto",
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
        log_freq=log_freq,
        device=device,
        amp=amp,
        imagenet=imagenet,
        resume=resume,
        seed=seed,
    )
    signal.signal(signal.SIGTERM, raise_interrupt)  # stop lerobot-train with it
    try:
        ckpt = train(req)
    except KeyboardInterrupt:
        typer.echo(f"trainer train: interrupted; resume from the last checkpoint in {out}")
        raise typer.Exit(130) from None
    except TrainError as err:
        typer.echo(f"trainer train: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"checkpoint: {ckpt}")
    typer.echo(f"loss curve: {out / 'loss.png'}")


def _eval_one(
    checkpoint: Path,
    split: str,
    trials: int,
    seed: int,
    max_sim_s: float,
    connect: str | None,
    workers: int,
    out: Path,
    resume: bool,
) -> dict:
    """One checkpoint's evaluation; each finished trial goes to a journal next to out
    first, so an interrupted run can go on with --resume."""
    from rich.progress import Progress

    from trainer.evaluate import EvalRequest, evaluate
    from trainer.journal import TrialJournal, journal_path, trials_in

    req = EvalRequest(
        checkpoint,
        split,
        trials,
        seed,
        max_sim_s,
        connect=connect,
        log_dir=out.parent / "eval_logs",
        workers=workers,
    )
    conditions = {"checkpoint": str(checkpoint.resolve()), "split": split, "max_sim_s": max_sim_s}
    journal = TrialJournal(journal_path(out), conditions)
    done = journal.open(resume)
    if resume:
        done = trials_in(out, conditions) | done
    kept = sum(s in done for s in range(seed, seed + trials))
    if kept:
        typer.echo(f"{checkpoint.parent.parent.parent.name} {split}: {kept} of {trials} trials "
                   "kept from an earlier run")  # fmt: skip

    def finished(trial: dict) -> None:
        journal.add(trial)
        bar.advance(task)

    try:
        with Progress(transient=True) as bar:
            task = bar.add_task(f"{checkpoint.name} {split}", total=trials, completed=kept)
            result = evaluate(req, progress=finished, done=done)
    finally:
        journal.close()
    out.write_text(json.dumps(result, indent=2))
    journal.finish()
    return result


@app.command("eval")
def eval_cmd(
    checkpoint: Annotated[Path, typer.Option(help="A pretrained_model folder.")],
    split: Annotated[str, typer.Option(help="trained or untrained bottles.")] = "trained",
    trials: Annotated[int, typer.Option(help="Trials (seeds seed..seed+N-1).")] = 50,
    seed: Annotated[int, typer.Option(help="First scenario seed.")] = 0,
    max_sim_s: Annotated[float, typer.Option(help="Time limit per trial (sim seconds).")] = 45.0,
    out: Annotated[Path | None, typer.Option(help="JSON file (default runs/evals/...).")] = None,
    compare: Annotated[
        Path | None, typer.Option(help="A second checkpoint, evaluated on the same seeds.")
    ] = None,
    connect: Annotated[str | None, typer.Option(help="Use a running stack at this router.")] = None,
    workers: Annotated[
        int, typer.Option(help="Sim robots running trials side by side (not with --connect).")
    ] = 1,
    resume: Annotated[
        bool,
        typer.Option("--resume", help="Keep the trials an interrupted run of this eval finished."),
    ] = False,
) -> None:
    """Evaluate a checkpoint in lockstep simulation; print the paper's Table I format."""
    from services.fabric import QueryError
    from trainer.journal import JournalError
    from trainer.report import compare as compare_md
    from trainer.report import details, table

    if split not in ("trained", "untrained"):
        raise typer.BadParameter("--split must be trained or untrained")
    if trials < 1:
        raise typer.BadParameter("--trials must be >= 1")
    if workers < 1 or (connect is not None and workers != 1):
        raise typer.BadParameter("--workers must be >= 1, and 1 with --connect")
    for ck in (checkpoint, compare):
        if ck is not None and not (ck / "config.json").is_file():
            raise typer.BadParameter(f"no checkpoint at {ck} (config.json missing)")
    setup_logging("warning")
    signal.signal(signal.SIGTERM, raise_interrupt)  # so the stack it started is stopped too
    stem = f"{checkpoint.parent.parent.parent.name}_{split}_s{seed}_n{trials}"
    out = out or Path("runs/evals") / f"{stem}.json"
    runs = [(checkpoint, out)]
    if compare is not None:
        runs.append((compare, out.with_name(out.stem + "_compare.json")))
    try:
        results = [
            _eval_one(ck, split, trials, seed, max_sim_s, connect, workers, path, resume)
            for ck, path in runs
        ]
    except KeyboardInterrupt:
        typer.echo(
            "trainer eval: interrupted; the finished trials are kept: run the same command "
            "with --resume to go on"
        )
        raise typer.Exit(130) from None
    except JournalError as err:
        typer.echo(f"trainer eval: {err}", err=True)
        raise typer.Exit(2) from None
    except (RuntimeError, QueryError) as err:  # a set-up error, not a policy's failure
        typer.echo(
            f"trainer eval: a trial failed: {err}; the finished trials are kept: run the "
            "same command with --resume to go on"
        )
        raise typer.Exit(1) from None
    typer.echo(table(results))
    for r in results:
        typer.echo(details(r))
    if compare is not None:
        typer.echo("")
        typer.echo(compare_md(results[0], results[1]))
    typer.echo(f"written: {out}")


@app.command("probe")
def probe_cmd(
    checkpoint: Annotated[Path, typer.Option(help="A pretrained_model folder.")],
    dataset: Annotated[Path, typer.Option(help="A dataset with the checkpoint's layout.")],
    episodes: Annotated[int, typer.Option(help="Probe the dataset's last N episodes.")] = 8,
    every: Annotated[int, typer.Option(help="Frames between samples.")] = 25,
    out: Annotated[Path | None, typer.Option(help="Also write the result as JSON.")] = None,
    repo_id: Annotated[str, typer.Option(help="The dataset's repo id.")] = "local/pnr",
) -> None:
    """What a checkpoint relies on per stage: its action error with images or wrench
    taken from another episode, against repeating the current joints."""
    from rich.progress import Progress

    from trainer.probe import ProbeRequest, probe, probe_table

    if not (checkpoint / "config.json").is_file():
        raise typer.BadParameter(f"no checkpoint at {checkpoint} (config.json missing)")
    if not (dataset / "meta" / "info.json").is_file():
        raise typer.BadParameter(f"no dataset at {dataset} (meta/info.json missing)")
    if episodes < 1 or every < 1:
        raise typer.BadParameter("--episodes and --every must be >= 1")
    setup_logging("warning")
    req = ProbeRequest(checkpoint, dataset, episodes, every, repo_id=repo_id)
    with Progress(transient=True) as bar:
        task = bar.add_task("probing", total=None)
        try:
            result = probe(
                req, progress=lambda n, total: bar.update(task, completed=n, total=total)
            )
        except ValueError as err:
            typer.echo(f"trainer probe: {err}", err=True)
            raise typer.Exit(2) from None
    typer.echo(probe_table(result))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2))
        typer.echo(f"written: {out}")


@app.command("table")
def table_cmd(
    evals: Annotated[Path, typer.Option(help="Folder of eval JSONs.")] = Path("runs/evals"),
    out: Annotated[Path, typer.Option(help="Markdown file to write.")] = Path("docs/RESULTS.md"),
    ft_episode: Annotated[
        Path | None, typer.Option(help="A successful episode MCAP for the F/T figure.")
    ] = None,
    discussion: Annotated[
        Path | None, typer.Option(help="Markdown to include after the tables (the analysis).")
    ] = None,
) -> None:
    """Regenerate docs/RESULTS.md from stored eval JSONs (Table I, F/T plot, provenance)."""
    from trainer.report import results_markdown

    files = sorted(evals.glob("*.json")) if evals.is_dir() else []
    results = [json.loads(f.read_text()) for f in files]
    figure = None
    if ft_episode is not None:
        from recorder.plot import plot_episode

        png = out.parent / "results_ft.png"
        plot_episode(ft_episode, png)
        figure = png.name
    out.parent.mkdir(parents=True, exist_ok=True)
    chart = None
    if results:
        from trainer.figure import plot_table

        chart = plot_table(results, out.parent / "results_table.png").name
    text = discussion.read_text() if discussion is not None else None
    out.write_text(results_markdown(results, figure=figure, discussion=text, chart=chart))
    typer.echo(f"{out}: {len(results)} evaluations")


if __name__ == "__main__":
    app()
