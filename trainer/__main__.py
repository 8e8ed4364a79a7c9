"""`python -m trainer`: trains FTACT and the ACT baseline with lerobot and evaluates them in
simulation.

train (stock lerobot-train with a preset), eval (lockstep sim through the policy
server, judged by sim truth), probe (what a checkpoint relies on, offline), table
(docs/RESULTS.md from stored evaluations), average (one policy from several checkpoints
of a run), export (a checkpoint to ship in models/).
"""

import json
from pathlib import Path
from typing import Annotated

import typer

from services.fabric.cli import setup_logging, stop_on_sigterm
from sim_robot.scenario import EVAL_SEEDS, FLYWHEEL_SEEDS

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
    save_freq: Annotated[
        int | None,
        typer.Option(
            help="Checkpoint every N steps (default: the preset's); --resume may change it."
        ),
    ] = None,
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
    init_from: Annotated[
        Path | None,
        typer.Option(
            help="Start a new run from these weights (a pretrained_model folder or a shipped "
            "model such as models/ftact): the preset's policy, fresh optimizer, this dataset's "
            "statistics; the record keeps the parent's steps and scenes."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 1000,
    augment: Annotated[
        bool | None,
        typer.Option(
            "--augment/--no-augment",
            help="lerobot image augmentation (colour jitter, small shifts); default: the "
            "preset's (small: on).",
        ),
    ] = None,
    include_failed: Annotated[
        bool,
        typer.Option(
            "--include-failed",
            help="Also learn from episodes recorded as failures (default: successful only).",
        ),
    ] = False,
) -> None:
    """Train FTACT or the ACT baseline with stock lerobot-train and a preset."""
    from trainer.train import TrainError, TrainRequest, train

    if not dataset.is_dir():
        raise typer.BadParameter(f"no such dataset folder: {dataset}")
    if init_from is not None and resume:
        raise typer.BadParameter("--init-from starts a new run; --resume continues one: not both")
    req = TrainRequest(
        dataset=dataset,
        variant=variant,
        preset=preset,
        out=out,
        repo_id=repo_id,
        steps=steps,
        batch_size=batch_size,
        log_freq=log_freq,
        save_freq=save_freq,
        device=device,
        amp=amp,
        imagenet=imagenet,
        resume=resume,
        init_from=init_from,
        seed=seed,
        augment=augment,
        include_failed=include_failed,
    )
    stop_on_sigterm()  # stop lerobot-train with it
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
    from_stage: str | None = None,
    variation: str = "store",
    wrench_input: str = "live",
) -> dict:
    """One checkpoint's evaluation; each finished trial goes to a journal next to out
    first, so an interrupted run can go on with --resume."""
    from rich.progress import Progress

    from trainer.evaluate import EvalRequest
    from trainer.journal import run_evaluation

    req = EvalRequest(
        checkpoint,
        split,
        trials,
        seed,
        max_sim_s,
        connect=connect,
        log_dir=out.parent / "eval_logs",
        workers=workers,
        from_stage=from_stage,
        variation=variation,
        wrench_input=wrench_input,
    )
    with Progress(transient=True) as bar:
        task = bar.add_task(f"{checkpoint.name} {split}", total=trials)

        def started(kept: int) -> None:
            if kept:
                typer.echo(f"{checkpoint.parent.parent.parent.name} {split}: {kept} of {trials} "
                           "trials kept from an earlier run")  # fmt: skip
                bar.update(task, completed=kept)

        return run_evaluation(
            req, out, resume, on_start=started, on_trial=lambda _: bar.advance(task)
        )


def run_name(checkpoint: Path) -> str:
    """The run a checkpoint belongs to: RUN/checkpoints/STEP/pretrained_model, or the
    folder itself for a shipped model (models/ftact)."""
    p = checkpoint.resolve()
    return p.parent.parent.parent.name if p.parent.parent.name == "checkpoints" else p.name


def _check_seeds(checkpoints: list[Path], split: str, seed: int, trials: int, allow: bool) -> None:
    """Refuse evaluation seeds a checkpoint was trained on (unless allowed: then warn)."""
    from trainer.report import training_record
    from trainer.seeds import training_overlap

    for ck in checkpoints:
        seen = training_overlap(
            training_record(str(ck.resolve())), split, range(seed, seed + trials)
        )
        if seen is None:
            typer.echo(
                f"WARNING: {ck} has no record of its training scenes; cannot check that the "
                "evaluation seeds are new to it",
                err=True,
            )
        elif seen:
            text = (
                f"{len(seen)} of the {trials} evaluation seeds ({split} {seen[0]}..{seen[-1]}) "
                f"are scenes {ck} was trained on"
            )
            if not allow:
                typer.echo(
                    f"trainer eval: {text}; choose other seeds (evaluation seeds start at "
                    "1000000) or pass --allow-training-seeds to measure that on purpose",
                    err=True,
                )
                raise typer.Exit(2)
            typer.echo(f"WARNING: {text} (--allow-training-seeds)", err=True)


@app.command("eval")
def eval_cmd(
    checkpoint: Annotated[Path, typer.Option(help="A pretrained_model folder.")],
    split: Annotated[str, typer.Option(help="trained or untrained bottles.")] = "trained",
    trials: Annotated[int, typer.Option(help="Trials (seeds seed..seed+N-1).")] = 50,
    seed: Annotated[
        int, typer.Option(help="First scenario seed (the evaluation block starts at 1000000).")
    ] = EVAL_SEEDS.start,
    max_sim_s: Annotated[
        float, typer.Option(help="Time limit per trial (sim seconds of the policy's part).")
    ] = 45.0,
    from_stage: Annotated[
        str | None,
        typer.Option(
            help="press or place: the scripted operator does the stages before it, then "
            "hands the robot to the policy; only the rest is judged."
        ),
    ] = None,
    variation: Annotated[
        str, typer.Option(help="store (scenes vary as in a store) or none (nominal scenes).")
    ] = "store",
    wrench: Annotated[
        str,
        typer.Option(
            help="live, or mean: --checkpoint (FTACT) reads its training data's mean wrench "
            "instead of the robot's, the closed-loop ablation of force feedback; --compare "
            "always reads the live one, so --compare with the same checkpoint pairs the two."
        ),
    ] = "live",
    allow_training_seeds: Annotated[
        bool,
        typer.Option(
            "--allow-training-seeds",
            help="Evaluate on seeds the checkpoint was trained on (memory, on purpose).",
        ),
    ] = False,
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
    if from_stage not in (None, "press", "place"):
        raise typer.BadParameter("--from-stage must be press or place")
    if variation not in ("store", "none"):
        raise typer.BadParameter("--variation must be store or none")
    if wrench not in ("live", "mean"):
        raise typer.BadParameter("--wrench must be live or mean")
    if wrench != "live" and connect is not None:
        raise typer.BadParameter("--wrench mean needs a stack of its own (no --connect)")
    for ck in (checkpoint, compare):
        if ck is not None and not (ck / "config.json").is_file():
            raise typer.BadParameter(f"no checkpoint at {ck} (config.json missing)")
    _check_seeds(
        [ck for ck in (checkpoint, compare) if ck], split, seed, trials, allow_training_seeds
    )
    setup_logging("warning")
    stop_on_sigterm()  # so the stack it started is stopped too
    stem = f"{run_name(checkpoint)}_{split}_s{seed}_n{trials}"
    if from_stage:
        stem += f"_from-{from_stage}"
    if variation != "store":
        stem += f"_var-{variation}"
    if wrench != "live":
        stem += f"_wrench-{wrench}"
    out = out or Path("runs/evals") / f"{stem}.json"
    runs = [(checkpoint, out)]
    if compare is not None:
        runs.append((compare, out.with_name(out.stem + "_compare.json")))
    try:
        results = [
            _eval_one(
                ck,
                split,
                trials,
                seed,
                max_sim_s,
                connect,
                workers,
                path,
                resume,
                from_stage,
                variation,
                wrench if i == 0 else "live",  # --compare: as it is
            )
            for i, (ck, path) in enumerate(runs)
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


@app.command("flywheel")
def flywheel_cmd(
    checkpoint: Annotated[
        Path, typer.Option(help="Policy 0: a run's pretrained_model folder, or models/ftact.")
    ],
    dataset: Annotated[Path, typer.Option(help="The data to fine-tune on with the interventions.")],
    out: Annotated[Path, typer.Option(help="Flywheel folder (its dataset, run, rounds).")] = Path(
        "runs/flywheel"
    ),
    rounds: Annotated[int, typer.Option(help="Rounds of recoveries + fine-tune.")] = 3,
    recoveries: Annotated[int, typer.Option(help="Recoveries per round.")] = 10,
    split: Annotated[str, typer.Option(help="trained or untrained scenes.")] = "trained",
    seed: Annotated[int, typer.Option(help="First recovery scene (the flywheel block).")] = (
        FLYWHEEL_SEEDS.start
    ),
    finetune_steps: Annotated[int, typer.Option(help="Training steps per round.")] = 1000,
    eval_trials: Annotated[int, typer.Option(help="Evaluation trials per policy.")] = 20,
    eval_seed: Annotated[int, typer.Option(help="First evaluation seed.")] = EVAL_SEEDS.start,
    max_sim_s: Annotated[float, typer.Option(help="Evaluation trial time limit.")] = 45.0,
    workers: Annotated[int, typer.Option(help="Sim robots per evaluation.")] = 2,
) -> None:
    """Recoveries through the supervisor, the operator's interventions into the data,
    fine-tune, evaluate; round after round (resumable: the same command goes on)."""
    from services.fabric import QueryError
    from trainer.flywheel import FlywheelError, FlywheelRequest, rounds_markdown, run_flywheel

    if not (checkpoint / "config.json").is_file():
        raise typer.BadParameter(f"no checkpoint at {checkpoint} (config.json missing)")
    if not (dataset / "meta" / "info.json").is_file():
        raise typer.BadParameter(f"no dataset at {dataset} (meta/info.json missing)")
    if split not in ("trained", "untrained"):
        raise typer.BadParameter("--split must be trained or untrained")
    setup_logging("warning")
    stop_on_sigterm()
    req = FlywheelRequest(
        checkpoint=checkpoint,
        dataset=dataset,
        out=out,
        rounds=rounds,
        recoveries=recoveries,
        split=split,
        seed=seed,
        finetune_steps=finetune_steps,
        eval_trials=eval_trials,
        eval_seed=eval_seed,
        eval_max_sim_s=max_sim_s,
        workers=workers,
    )
    try:
        records = run_flywheel(req, echo=typer.echo)
    except KeyboardInterrupt:
        typer.echo("trainer flywheel: interrupted; run the same command to go on")
        raise typer.Exit(130) from None
    except (FlywheelError, RuntimeError, QueryError) as err:
        typer.echo(f"trainer flywheel: {err}; run the same command to go on", err=True)
        raise typer.Exit(1) from None
    typer.echo(rounds_markdown(records))
    typer.echo(f"plot: {out / 'flywheel.png'}")


@app.command("probe")
def probe_cmd(
    checkpoint: Annotated[Path, typer.Option(help="A pretrained_model folder.")],
    dataset: Annotated[Path, typer.Option(help="A dataset with the checkpoint's layout.")],
    episodes: Annotated[int, typer.Option(help="Probe the dataset's last N episodes.")] = 8,
    every: Annotated[int, typer.Option(help="Frames between samples.")] = 25,
    out: Annotated[Path | None, typer.Option(help="Also write the result as JSON.")] = None,
    repo_id: Annotated[str, typer.Option(help="The dataset's repo id.")] = "local/pnr",
    forces: Annotated[
        str,
        typer.Option(
            help="FTACT: force sweep, newtons (comma-separated; empty for none): how far "
            "the first action jumps when the wrench grows to each."
        ),
    ] = "0,22,45,90,150",
) -> None:
    """What a checkpoint relies on per stage: its action error with images or wrench
    taken from another episode, against repeating the current joints; and for FTACT,
    how far its first action jumps when the force grows beyond what a stage saw."""
    from rich.progress import Progress

    from trainer.probe import ProbeRequest, probe, probe_table, sweep_table

    if not (checkpoint / "config.json").is_file():
        raise typer.BadParameter(f"no checkpoint at {checkpoint} (config.json missing)")
    if not (dataset / "meta" / "info.json").is_file():
        raise typer.BadParameter(f"no dataset at {dataset} (meta/info.json missing)")
    if episodes < 1 or every < 1:
        raise typer.BadParameter("--episodes and --every must be >= 1")
    setup_logging("warning")
    try:
        sweep = tuple(float(f) for f in forces.split(",") if f.strip())
    except ValueError:
        raise typer.BadParameter(f"--forces {forces!r}: newtons, comma-separated") from None
    req = ProbeRequest(checkpoint, dataset, episodes, every, repo_id=repo_id, forces=sweep)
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
    if result["force_sweep"]:
        typer.echo("\n" + sweep_table(result))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2))
        typer.echo(f"written: {out}")


@app.command("export")
def export_cmd(
    checkpoint: Annotated[Path, typer.Argument(help="A pretrained_model folder of a run.")],
    out: Annotated[Path, typer.Option(help="Folder to write, e.g. models/ftact.")],
    replace: Annotated[
        bool, typer.Option("--replace", help="Overwrite --out (ship only a better one).")
    ] = False,
) -> None:
    """Store a checkpoint compactly to ship it: bf16 weights, its processors, its training
    record and loss curve. `trainer eval --checkpoint OUT` and the demo load it as it is."""
    from trainer.export import export_checkpoint

    try:
        done = export_checkpoint(checkpoint, out, replace)
    except ValueError as err:
        typer.echo(f"trainer export: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(
        f"{done['out']}: step {done['step']}, {done['parameters'] / 1e6:.1f} M parameters, "
        f"{done['source_mb']} MB -> {done['stored_mb']} MB (bf16)"
    )


@app.command("average")
def average_cmd(
    checkpoints: Annotated[
        list[Path], typer.Argument(help="Two or more pretrained_model folders of one run.")
    ],
    out: Annotated[Path, typer.Option(help="Folder to write (a pretrained_model folder).")],
    replace: Annotated[bool, typer.Option("--replace", help="Overwrite --out.")] = False,
) -> None:
    """Average the weights of a run's checkpoints into one policy (stochastic weight
    averaging): one policy from a stretch of the run, not one point of it. `trainer eval`
    and `trainer export` take the result as they take a checkpoint."""
    from trainer.average import average_checkpoints

    try:
        done = average_checkpoints(checkpoints, out, replace)
    except ValueError as err:
        typer.echo(f"trainer average: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"{done['out']}: {done['tensors']} tensors averaged over steps {done['steps']}")


@app.command("chain")
def chain_cmd(
    models: Annotated[
        list[Path], typer.Argument(help="Shipped model folders, e.g. models/ftact models/act.")
    ],
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("docs/training_chain.png"),
) -> None:
    """Plot the training chain: each model's loss over the total steps of its links (the
    chain_loss.csv its export wrote), with the step where each link began."""
    from trainer.chain import CHAIN_CSV, plot_chain

    missing = [str(m) for m in models if not (m / CHAIN_CSV).is_file()]
    if missing:
        typer.echo(f"trainer chain: no {CHAIN_CSV} in {', '.join(missing)}", err=True)
        raise typer.Exit(2)
    typer.echo(f"written: {plot_chain(models, out)}")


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
    flywheel: Annotated[
        Path | None,
        typer.Option(help="A flywheel folder (rounds.jsonl, flywheel.png) beside --out."),
    ] = None,
) -> None:
    """Regenerate docs/RESULTS.md from stored eval JSONs (Table I, F/T plot, provenance)."""
    from trainer.report import results_markdown

    files = sorted(evals.glob("*.json")) if evals.is_dir() else []
    results = [json.loads(f.read_text()) for f in files]
    png = out.parent / "results_ft.png"  # drawn anew from --ft-episode, else kept as it is
    if ft_episode is not None:
        from recorder.plot import plot_episode

        plot_episode(ft_episode, png)
    figure = png.name if png.is_file() else None
    out.parent.mkdir(parents=True, exist_ok=True)
    chart = None
    full = [r for r in results if not r.get("from_stage")]
    if full:
        from trainer.figure import plot_table

        chart = plot_table(full, out.parent / "results_table.png").name
    text = discussion.read_text() if discussion is not None else None
    rounds = None
    if flywheel is not None:
        from trainer.flywheel import flywheel_section

        if not (flywheel / "rounds.jsonl").is_file():
            raise typer.BadParameter(f"no flywheel rounds at {flywheel / 'rounds.jsonl'}")
        rounds = flywheel_section(flywheel, out.parent)
    out.write_text(
        results_markdown(results, figure=figure, discussion=text, chart=chart, flywheel=rounds)
    )
    typer.echo(f"{out}: {len(results)} evaluations")


if __name__ == "__main__":
    app()
