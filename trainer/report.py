"""Markdown for evaluations: the paper's Table I format, paired comparisons, RESULTS.md."""

from __future__ import annotations

import json
from pathlib import Path

from trainer.stats import mcnemar_exact

STAGES = ("pick", "press", "place")


def record_folder(checkpoint: str | Path) -> Path | None:
    """The folder holding a checkpoint's pnr_train.json: its run (RUN/checkpoints/STEP/
    pretrained_model), or the checkpoint itself for a shipped model; None if foreign."""
    p = Path(checkpoint)
    return next((d for d in (p, *p.parents) if (d / "pnr_train.json").is_file()), None)


def training_record(checkpoint: str) -> dict:
    """The run's pnr_train.json (see trainer.train.RunRecord), or {} for foreign checkpoints.

    A checkpoint older than the run's newest gets its own step, and its training time
    from the run's loss.csv where that row has it; wall time describes the whole run and
    is left out."""
    folder = record_folder(checkpoint)
    if folder is None:
        return {}
    rec = json.loads((folder / "pnr_train.json").read_text())
    step_file = Path(checkpoint).parent / "training_state" / "training_step.json"
    if step_file.is_file():
        step = int(json.loads(step_file.read_text())["step"])
        if step != rec.get("step"):
            rec.update(step=step, run_step=rec.get("step"), wall_s=None)
            rec["train_s"] = _train_s_at(folder, step)
    return rec


def _train_s_at(folder: Path, step: int) -> float | None:
    """The run's training time at `step`, from its loss.csv (None where not written)."""
    from trainer.train import read_loss_csv

    return next((train_s for s, _, train_s in read_loss_csv(folder) if s == step), None)


def record_of(ev: dict) -> dict:
    """The training record an evaluation carries, else the one beside its checkpoint."""
    return ev.get("training") or training_record(ev["checkpoint"])


def policy_name(ev: dict, ablation: bool = True) -> str:
    """Variant and preset from the training record, else the folder name; `ablation`:
    with the evaluation's wrench ablation, if any (the checkpoint is the same)."""
    rec = record_of(ev)
    suffix = ", mean wrench" if ablation and ev.get("wrench_input", "live") != "live" else ""
    if rec:
        averaged = ", averaged" if rec.get("averaged") else ""
        return f"{rec['variant'].upper()} ({rec['preset']}{averaged}{suffix})"
    return Path(ev["checkpoint"]).name + suffix


def rate_cell(stat: dict) -> str:
    lo, hi = stat["ci95"]
    return f"{100 * stat['rate']:.0f}% [{100 * lo:.0f}-{100 * hi:.0f}]"


def by_operator(ev: dict) -> tuple[str, ...]:
    """The stages the scripted operator did before handing over (from-stage evaluations)."""
    start = ev.get("from_stage")
    return STAGES[: STAGES.index(start)] if start else ()


def table(evals: list[dict]) -> str:
    lines = [
        "| policy | bottles | trials | Pick | Press | Place | Total | standing at the end |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for ev in evals:
        s = ev["summary"]
        end = s.get("ended_standing")
        cells = [
            "operator" if st in by_operator(ev) else rate_cell(s["stages"][st]) for st in STAGES
        ] + [rate_cell(s["total"]), rate_cell(end) if end else "-"]
        lines.append(
            f"| {policy_name(ev)} | {ev['split']} | {s['trials']} | " + " | ".join(cells) + " |"
        )
    lines.append("")
    lines.append(
        "Cumulative success per stage (a stage counts only after the previous one), "
        "Wilson 95% intervals in brackets. Standing at the end: the bottle on the table "
        "within 10 deg of vertical with no finger on it when the trial stopped, by any route "
        "(Press counts only with the bottle within 15 deg of upright in the grasp); "
        "- where the evaluation predates that record."
    )
    if any(by_operator(ev) for ev in evals):
        lost = sum(ev["summary"].get("operator_failed", 0) for ev in evals)
        lines.append(
            "From a stage: the scripted operator did the stages marked `operator` and handed "
            "the robot over; the rates are conditional on that handover (trials whose lead-in "
            f"the operator did not finish are left out: {lost} in these evaluations)."
        )
    return "\n".join(lines)


def details(ev: dict) -> str:
    s = ev["summary"]
    times = ", ".join(
        f"{st} {s['stages'][st]['mean_time_s']:.1f} s"
        for st in STAGES
        if s["stages"][st]["mean_time_s"] is not None and st not in by_operator(ev)
    )
    e = s["escalation_vs_truth"]
    text = (
        f"- {policy_name(ev)}, {ev['split']}: mean time to stage: {times or '-'}; "
        f"supervisor detectors vs truth: escalated on {e['escalated_and_failed']} failures, "
        f"missed {e['missed_failure']}, escalated {e['escalated_but_succeeded']} successes, "
        f"quiet on {e['quiet_and_succeeded']} successes."
    )
    pf = s.get("pick_failures")  # older evaluations lack it
    if pf and pf["trials"]:
        near = pf["closest_m_median"]
        text += (
            f" Without a Pick ({pf['trials']}): the tool came within "
            f"{'-' if near is None else f'{100 * near:.1f} cm'} of the bottle (median), "
            f"a finger touched it in {pf['touched']}, both held it in {pf['held']}."
        )
    pr = s.get("press_failures")  # older evaluations lack it
    if pr and pr["trials"] and pr["held_tilt_min_deg_median"] is not None:
        text += (
            f" Picked but not pressed ({pr['trials']}): the bottle turned to "
            f"{pr['held_tilt_min_deg_median']:.0f} deg from upright in the grasp at best (median)."
        )
    end = s.get("ended_standing")
    if end and end["success"]:
        text += (
            f" The bottle stood at the end in {end['success']} "
            f"({end['success'] - s['total']['success']} of them failed by the stages)."
        )
    if s.get("quiet_and_not_standing") is not None:
        text += (
            f" Ended with no escalation and no standing bottle (a fall ends a trial at once): "
            f"{s['quiet_and_not_standing']}."
        )
    return text


def compare(a: dict, b: dict) -> str:
    """Per-stage difference of two evaluations on the same seeds, exact McNemar test."""
    seeds_a = [t["seed"] for t in a["trials"]]
    if seeds_a != [t["seed"] for t in b["trials"]]:
        raise ValueError("the evaluations did not use the same seeds")
    kept = [
        (x, y)
        for x, y in zip(a["trials"], b["trials"], strict=True)
        if not (x.get("operator_failed") or y.get("operator_failed"))
    ]
    lines = [
        f"| stage | {policy_name(a)} | {policy_name(b)} "
        "| difference | only A | only B | McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    ends = all(x.get("end") and y.get("end") for x, y in kept)
    for st in (*STAGES, "total", *(("standing at the end",) if ends else ())):
        if st in by_operator(a):
            continue

        def ok(t, stage=st):
            if stage == "standing at the end":
                return t["end"]["standing"]
            return t["success"] if stage == "total" else t["stages"][stage] is not None

        pa = [ok(x) for x, _ in kept]
        pb = [ok(y) for _, y in kept]
        only_a = sum(x and not y for x, y in zip(pa, pb, strict=True))
        only_b = sum(y and not x for x, y in zip(pa, pb, strict=True))
        ra, rb = sum(pa) / len(pa), sum(pb) / len(pb)
        lines.append(
            f"| {st} | {100 * ra:.0f}% | {100 * rb:.0f}% | {100 * (ra - rb):+.0f} pts | "
            f"{only_a} | {only_b} | {mcnemar_exact(only_a, only_b):.3f} |"
        )
    return "\n".join(lines)


def shown(path: str) -> str:
    """A path as people should read it: relative when under the current folder (the
    repository), so RESULTS.md does not carry one machine's layout."""
    p = Path(path)
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def eval_command(ev: dict) -> str:
    """The command that reproduces an evaluation, and what it covered."""
    n = len(ev["trials"])
    last = ev["seed"] + n - 1
    workers = f" --workers {ev['workers']}" if ev.get("workers", 1) > 1 else ""
    extra = f" --from-stage {ev['from_stage']}" if ev.get("from_stage") else ""
    variation = ev.get("variation", "none")  # older evaluations: the nominal scenes
    if variation != "store":
        extra += f" --variation {variation}"
    return (
        f"`python -m trainer eval --checkpoint {shown(ev['checkpoint'])} --split {ev['split']} "
        f"--trials {n} --seed {ev['seed']}{workers}{extra}`: seeds "
        f"{ev['seed']}..{last}, limit {ev['max_sim_s']:.0f} s of sim time"
    )


def training_table(evals: list[dict]) -> str:
    """One row per distinct checkpoint: the data, preset, steps and time that made it."""
    from trainer.train import chain_steps, chain_train_s

    lines = [
        "| policy | checkpoint | dataset | episodes / frames | steps "
        "| training / wall time | device |",
        "|---|---|---|---|---|---|---|",
    ]
    seen = set()
    for ev in evals:
        if ev["checkpoint"] in seen:
            continue
        seen.add(ev["checkpoint"])
        rec = record_of(ev)
        if not rec:
            name = policy_name(ev, ablation=False)
            lines.append(f"| {name} | `{shown(ev['checkpoint'])}` | - | - | - | - | - |")
            continue
        train_s, wall_s = rec.get("train_s"), rec.get("wall_s")
        times = " / ".join(f"{s / 3600:.1f} h" for s in (train_s, wall_s) if s) or "-"
        if wall_s and rec.get("invocations", 1) > 1:
            times += f" ({rec['invocations']} runs)"
        steps = str(rec.get("step", "-"))
        if rec.get("init_from"):  # a link of the training chain: the chain's totals too
            steps += f" ({chain_steps(rec)} in the chain)"
            times += f"; {chain_train_s(rec) / 3600:.1f} h in the chain"
        if rec.get("averaged"):  # trainer average: the mean of these checkpoints' weights
            averaged = ", ".join(map(str, rec["averaged"]["steps"]))
            steps += f"; weights averaged over steps {averaged}"
        device = rec.get("device", "-") + (" (bf16 autocast)" if rec.get("amp") else "")
        episodes = str(rec.get("episodes", "-"))
        if rec.get("failed_episodes_left_out"):
            episodes += f" ({rec['failed_episodes_left_out']} failed left out)"
        lines.append(
            f"| {policy_name(ev, ablation=False)} | `{shown(ev['checkpoint'])}` "
            f"| `{shown(rec.get('dataset', '-'))}` "
            f"({rec.get('layout', '-')}, {'x'.join(map(str, rec.get('image_size', [])))}) | "
            f"{episodes} / {rec.get('frames', '-')} | {steps} | "
            f"{times} | {device} |"
        )
    return "\n".join(lines)


TIMES_NOTE = (
    "Training time is lerobot's per-step timers summed (update and data wait); "
    "wall time is every `trainer train` invocation's wall clock summed, start-up included "
    "(a run resumed after an interruption has several)."
)


def results_markdown(
    evals: list[dict],
    figure: str | None,
    discussion: str | None = None,
    chart: str | None = None,
    flywheel: str | None = None,
) -> str:
    full = [ev for ev in evals if not ev.get("from_stage")]
    parts = [
        "# Results: the simulated Table I",
        "",
        "Regenerated by `python -m trainer table` from the evaluation JSONs; do not edit.",
        "",
        table(full) if full else "No full evaluations stored yet.",
        "",
        *([f"![Table I]({chart})", ""] if chart else []),
        *[details(ev) for ev in full],
    ]
    pairs = paired(full)
    if pairs:
        parts += ["", "## FTACT against ACT on the same seeds", ""]
        for a, b in pairs:
            parts += [f"{a['split'].capitalize()} bottles:", "", compare(a, b), ""]
    for stage in ("press", "place"):
        part = [ev for ev in evals if ev.get("from_stage") == stage]
        if not part:
            continue
        parts += [
            "",
            f"## From {stage.capitalize()}: the operator hands over, the policy finishes",
            "",
            table(part),
            "",
            *[details(ev) for ev in part],
        ]
        for a, b in paired(part):
            parts += ["", f"{a['split'].capitalize()} bottles, paired:", "", compare(a, b)]
    if flywheel:
        parts += ["", flywheel.strip()]
    if discussion:
        parts += ["", discussion.strip()]
    if evals:
        parts += ["", "## Policies", "", training_table(evals), "", TIMES_NOTE]
    parts += [
        "",
        "## How these were produced",
        "",
        *[f"- {eval_command(ev)}" for ev in evals],
    ]
    if figure:
        parts += ["", "## Wrist force/torque of a successful episode", "", f"![F/T]({figure})"]
    return "\n".join(parts) + "\n"


def paired(evals: list[dict]) -> list[tuple[dict, dict]]:
    """(FTACT, ACT) evaluations of one split on identical seeds, for the paired test."""
    variants = [record_of(ev).get("variant") for ev in evals]
    seeds = [[t["seed"] for t in ev["trials"]] for ev in evals]
    same = ("split", "from_stage", "variation")
    live = [ev.get("wrench_input", "live") == "live" for ev in evals]
    return [
        (a, b)
        for i, a in enumerate(evals)
        for j, b in enumerate(evals)
        if variants[i] == "ftact"
        and variants[j] == "act"
        and live[i]
        and live[j]
        and all(a.get(k) == b.get(k) for k in same)
        and seeds[i] == seeds[j]
    ]
