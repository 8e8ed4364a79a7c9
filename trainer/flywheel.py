"""The handover flywheel: the policy's failures come back as the operator's interventions.

Round r (0, 1, ...) with policy r:
1. recoveries: K fallen-bottle recoveries through the real stack (supervisor REST,
   policy server, lockstep sim robot with cameras, recorder, scripted operator on
   standby), each on a fresh scene from the flywheel block of seeds; every escalation
   is finished by the operator in a recorded intervention session;
2. data: the interventions that ended in success (only what the operator did: the
   recorder marks a session that starts inside a recovery `source: intervention`) are
   converted into the flywheel's own copy of the dataset;
3. fine-tune: the run goes on from policy r's checkpoint (lerobot resume: optimizer
   and step carry on) for `finetune_steps` on the grown dataset -> policy r+1. Policy 0
   may also be an exported model (models/ftact: weights, no optimizer): round 0's
   fine-tune then starts the flywheel's run from it (`--init-from`) and the later rounds
   resume that run;
4. evaluate policy r+1 on the fixed evaluation seeds (round 0 also evaluates policy 0).
`rounds.jsonl` gets one line per round: handover rate of policy r with its Wilson
interval, the recoveries' outcomes, frames and episodes added, training time, the
evaluation's summary. Every part that finished is kept, down to single recoveries, so
the same command resumes an interrupted flywheel.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx

from schemas import RecoveryState
from sim_robot.scenario import EVAL_SEEDS, FLYWHEEL_SEEDS
from trainer.stats import wilson


@dataclass
class FlywheelRequest:
    checkpoint: Path  # policy 0: a pretrained_model folder of a `trainer train` run, or exported
    dataset: Path  # the dataset that run trained on (the interventions join a copy)
    out: Path
    rounds: int = 3
    recoveries: int = 10
    split: str = "trained"
    seed: int = FLYWHEEL_SEEDS.start
    finetune_steps: int = 1000
    eval_trials: int = 20
    eval_seed: int = EVAL_SEEDS.start
    eval_max_sim_s: float = 45.0
    workers: int = 2
    variation: str = "store"
    recovery_timeout_s: float = 600.0

    def recovery_seed(self, round_: int, i: int) -> int:
        return self.seed + round_ * self.recoveries + i


class FlywheelError(Exception):
    pass


def _jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut off by a crash
    return out


def _append(path: Path, row: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


# ---------------------------------------------------------------- the run's own copy


def prepare(req: FlywheelRequest) -> tuple[Path, Path]:
    """The flywheel's dataset and run folders: copies of the base ones, made once. From an
    exported model the run folder is left for round 0's fine-tune to start."""
    from trainer.report import training_record

    ds, run = req.out / "dataset", req.out / "run"
    up = req.checkpoint.resolve().parents  # RUN/checkpoints/STEP/pretrained_model, or not
    src_run = up[2] if len(up) > 2 else up[-1]
    in_run = len(up) > 2 and (src_run / "pnr_train.json").is_file()
    if not in_run and not training_record(str(req.checkpoint.resolve())):
        raise FlywheelError(
            f"{req.checkpoint} is neither in a `trainer train` run nor an exported model "
            "(no pnr_train.json)"
        )
    if not ds.exists():
        shutil.copytree(req.dataset, ds.with_name("dataset.tmp"), dirs_exist_ok=True)
        os.replace(ds.with_name("dataset.tmp"), ds)
    if in_run and not run.exists():
        tmp = run.with_name("run.tmp")
        step_dir = req.checkpoint.resolve().parent
        (tmp / "checkpoints").mkdir(parents=True, exist_ok=True)
        shutil.copytree(step_dir, tmp / "checkpoints" / step_dir.name, dirs_exist_ok=True)
        last = tmp / "checkpoints" / "last"
        if not last.exists():
            last.symlink_to(step_dir.name)
        for name in ("pnr_train.json", "loss.csv"):
            if (src_run / name).is_file():
                shutil.copy2(src_run / name, tmp / name)
        _retarget(tmp, run, ds)
        os.replace(tmp, run)
    return ds, run


def _retarget(copy: Path, run: Path, ds: Path) -> None:
    """Point the copied run's saved configuration at its own run folder (`run`, where the
    copy is about to be moved) and its own dataset."""
    for cfg in copy.glob("checkpoints/*/pretrained_model/train_config.json"):
        doc = json.loads(cfg.read_text())
        doc["output_dir"] = str(run.resolve())
        doc["dataset"]["root"] = str(ds.resolve())
        cfg.write_text(json.dumps(doc, indent=4))


def checkpoint_of(run: Path) -> Path:
    return run / "checkpoints" / "last" / "pretrained_model"


def policy_of(req: FlywheelRequest, run: Path) -> Path:
    """The current policy: the run's newest checkpoint, or policy 0 (an exported model)
    while round 0's fine-tune has not yet written one."""
    from trainer.train import last_step

    return checkpoint_of(run) if last_step(run) > 0 else req.checkpoint


# ---------------------------------------------------------------- 1. recoveries


def run_recoveries(
    req: FlywheelRequest, round_: int, checkpoint: Path, echo: Callable[[str], None]
) -> list[dict]:
    """K recoveries of policy `checkpoint` through the stack; journalled one by one."""
    import schemas as s
    from deploy.demo import wait_http, wait_robot
    from deploy.launcher import Launcher
    from deploy.stack import embedded_stack, free_port, router_service, stack_env
    from services.fabric import TypedSubscriber, ZenohSettings, open_session, query

    folder = req.out / f"round_{round_}"
    journal = folder / "recoveries.jsonl"
    done = {r["seed"]: r for r in _jsonl(journal)}
    seeds = [req.recovery_seed(round_, i) for i in range(req.recoveries)]
    todo = [sd for sd in seeds if sd not in done]
    if not todo:
        return [done[sd] for sd in seeds]
    folder.mkdir(parents=True, exist_ok=True)
    port, router_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{router_port}"
    services = [
        router_service(endpoint),
        *embedded_stack(
            robots=1,
            port=port,
            data=folder,
            checkpoint=str(checkpoint.resolve()),
            clock="lockstep",
            scenario=todo[0],
            console_port=None,
        ),
    ]
    token = secrets.token_urlsafe(16)
    launcher = Launcher(
        services,
        folder / "logs",
        env={
            "PNR_API_TOKEN": token,
            "PNR_POLICY_CHECKPOINT_ROOTS": json.dumps([str(checkpoint.resolve())]),
            **stack_env(services, endpoint),
        },
        on_event=lambda name, text: None,
    )
    base = f"http://127.0.0.1:{port}"
    z = None
    try:
        launcher.start(ready_timeout_s=240)
        wait_http(base, 60)
        wait_robot(base, "ghost-01", 60, token)
        z = open_session(ZenohSettings(connect=[endpoint]))
        truth = TypedSubscriber(z, s.keys.sim_truth("ghost-01"), s.SimTruth, handler="latest")
        for sd in todo:
            reply = query(
                z,
                s.keys.sim_reset("ghost-01"),
                s.SimResetRequest(seed=sd, split=req.split, variation=req.variation),
                s.SimResetReply,
                timeout=60,
            )
            if not reply.ok:
                raise FlywheelError(f"sim reset {sd} failed: {reply.reason}")
            time.sleep(1.5)  # a status of the new scene reaches the operator and recorder
            row = _one_recovery(base, token, sd, req.recovery_timeout_s)
            row["truth"] = _truth_now(truth)
            _append(journal, row)
            done[sd] = row
            where = f" (escalated at {row['escalation_stage']})" if row["escalated"] else ""
            echo(f"  round {round_} recovery {sd}: {row['state']}{where}")
    finally:
        if z is not None:
            truth.close()
            z.close()
        launcher.stop()
    return [done[sd] for sd in seeds]


def _truth_now(sub, timeout_s: float = 5.0) -> dict | None:
    """Where the bottle is as the recovery ends, from sim truth (None: no sample came)."""
    from sim_robot.judge import end_state

    sub.drain()  # a sample from before the recovery ended is not the end
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = sub.drain()
        if got is not None:
            return end_state(got)
        time.sleep(0.05)
    return None


def _one_recovery(base: str, token: str, seed: int, timeout_s: float) -> dict:
    t0 = time.monotonic()
    auth = {"Authorization": f"Bearer {token}"}
    r = httpx.post(
        f"{base}/v1/recoveries",
        json={"robot_id": "ghost-01", "case": "fallen_bottle"},
        headers=auth,
        timeout=10,
    )
    if r.status_code != 202:
        raise FlywheelError(f"POST /v1/recoveries -> {r.status_code}: {r.text}")
    rid = r.json()["id"]
    doc = r.json()
    while not RecoveryState(doc["state"]).terminal:
        if time.monotonic() - t0 > timeout_s:
            raise FlywheelError(f"recovery {rid} (seed {seed}) not finished in {timeout_s:.0f} s")
        time.sleep(1.0)
        doc = httpx.get(f"{base}/v1/recoveries/{rid}", timeout=10, headers=auth).json()
    esc = doc.get("escalation")
    time.sleep(2.0)  # the recorder closes the intervention's file
    return {
        "seed": seed,
        "recovery_id": rid,
        "state": doc["state"],
        "reason": doc.get("reason"),
        "escalated": esc is not None,
        "escalation_stage": esc["stage"] if esc else None,
        "escalation_why": esc["why"] if esc else None,
        "wall_s": round(time.monotonic() - t0, 1),
    }


# ---------------------------------------------------------------- 2. data


def interventions(folder: Path, recovery_ids: set[str]) -> list[Path]:
    """The round's successful intervention episodes (the operator's part only)."""
    from recorder.mcap_io import read_metadata

    out = []
    for path in sorted((folder / "episodes").glob("*.mcap")):
        try:
            meta_all = read_metadata(path)
        except Exception:  # noqa: BLE001 - a file cut short: not data
            continue
        meta = {**meta_all.get("episode_start", {}), **meta_all.get("episode", {})}
        if (
            meta.get("source") == "intervention"
            and meta.get("recovery_id") in recovery_ids
            and meta.get("outcome") == "success"
        ):
            out.append(path)
    return out


def add_interventions(ds: Path, files: list[Path]) -> dict:
    """Convert into the flywheel's dataset (same layout and size); what was added."""
    from recorder.convert import ConvertOptions, convert
    from trainer.train import dataset_layout, dataset_size

    if not files:
        return {"episodes": 0, "frames": 0}
    layout = dataset_layout(ds)
    before = dataset_size(ds)
    report = convert(
        files,
        ConvertOptions(
            out=ds, layout=layout["layout"], image_size=tuple(layout["image_size"]), progress=False
        ),
    )
    after = dataset_size(ds)
    return {
        "episodes": after["episodes"] - before["episodes"],
        "frames": after["frames"] - before["frames"],
        "skipped": [f"{r.path}: {r.reason}" for r in report.results if r.status == "skipped"],
    }


# ---------------------------------------------------------------- 3. fine-tune, 4. evaluate


def finetune(
    req: FlywheelRequest, ds: Path, run: Path, plan_file: Path, echo: Callable[[str], None]
) -> dict:
    """Round r's fine-tune, to the step planned when it first started: one killed midway
    goes on from its last checkpoint to the same step, not `finetune_steps` beyond it."""
    from trainer.report import training_record
    from trainer.train import TrainRequest, last_step, train

    started = last_step(run) > 0  # else policy 0 is an exported model and no run exists yet
    rec = (
        json.loads((run / "pnr_train.json").read_text())
        if started
        else training_record(str(req.checkpoint.resolve()))
    )
    if plan_file.is_file():
        plan = json.loads(plan_file.read_text())
    else:
        start = last_step(run)
        plan = {
            "from_step": start,
            "to_step": start + req.finetune_steps,
            "train_s_before": rec.get("train_s", 0.0) if started else 0.0,  # all tries
        }
        plan_file.parent.mkdir(parents=True, exist_ok=True)
        plan_file.write_text(json.dumps(plan))
    t0 = time.monotonic()
    if last_step(run) < plan["to_step"]:
        if not started:  # (a start killed before its first checkpoint left nothing to keep)
            shutil.rmtree(run, ignore_errors=True)
        log = (plan_file.parent / "train.log").open("a")  # lerobot's output, this round's
        with log:
            train(
                TrainRequest(
                    dataset=ds,
                    variant=rec["variant"],
                    preset=rec["preset"],
                    out=run,
                    resume=started,
                    init_from=None if started else req.checkpoint.resolve(),
                    steps=plan["to_step"],
                ),
                echo=lambda line: log.write(line + "\n"),
            )
    after = json.loads((run / "pnr_train.json").read_text())
    wall = time.monotonic() - t0  # this command's part
    echo(f"  fine-tuned {plan['from_step']} -> {last_step(run)} steps in {wall:.0f} s")
    return {
        "from_step": plan["from_step"],
        "to_step": last_step(run),
        "train_s": round(after.get("train_s", 0.0) - plan["train_s_before"], 1),
        "wall_s": round(wall, 1),
    }


def evaluate_policy(req: FlywheelRequest, checkpoint: Path, out: Path) -> dict:
    """The fixed evaluation of one round's policy (kept, and journalled trial by trial: a
    resume redoes neither the evaluation nor its finished trials)."""
    from trainer.evaluate import EvalRequest
    from trainer.journal import run_evaluation
    from trainer.report import training_record
    from trainer.seeds import training_overlap

    if out.is_file():
        return json.loads(out.read_text())
    seeds = range(req.eval_seed, req.eval_seed + req.eval_trials)
    seen = training_overlap(training_record(str(checkpoint.resolve())), req.split, seeds)
    if seen:
        raise FlywheelError(f"evaluation seeds {seen[:5]}... are scenes the policy was trained on")
    out.parent.mkdir(parents=True, exist_ok=True)
    ev = EvalRequest(
        checkpoint,
        req.split,
        req.eval_trials,
        req.eval_seed,
        req.eval_max_sim_s,
        log_dir=out.parent / "eval_logs",
        workers=req.workers,
        variation=req.variation,
    )
    return run_evaluation(ev, out, resume=True)


def truth_standing(rows: list[dict]) -> int | None:
    """Recoveries that left the bottle standing, by sim truth; None when a row lacks it."""
    if any(row.get("truth") is None for row in rows):
        return None
    return sum(row["truth"]["standing"] for row in rows)


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson(k, n)
    return {"k": k, "n": n, "rate": k / n if n else 0.0, "ci95": [lo, hi]}


def run_flywheel(req: FlywheelRequest, echo: Callable[[str], None] = print) -> list[dict]:
    """Every round not yet in rounds.jsonl; returns all rounds' records."""
    if req.rounds < 1 or req.recoveries < 1:
        raise FlywheelError("rounds and recoveries must be >= 1")
    req.out.mkdir(parents=True, exist_ok=True)
    ds, run = prepare(req)
    records_file = req.out / "rounds.jsonl"
    records = {r["round"]: r for r in _jsonl(records_file)}
    base_eval = evaluate_policy(req, policy_of(req, run), req.out / "round_0" / "eval_before.json")
    for r in range(req.rounds):
        if r in records:
            continue
        echo(f"round {r}: {req.recoveries} recoveries with policy {r}")
        ckpt = policy_of(req, run)
        rows = run_recoveries(req, r, ckpt, echo)
        escalated = sum(row["escalated"] for row in rows)
        autonomous = sum(row["state"] == "succeeded" for row in rows)
        files = interventions(req.out / f"round_{r}", {row["recovery_id"] for row in rows})
        added = add_interventions(ds, files)
        echo(f"  {len(files)} interventions -> {added['frames']} frames added")
        trained = finetune(req, ds, run, req.out / f"round_{r}" / "finetune.json", echo)
        ev = evaluate_policy(req, checkpoint_of(run), req.out / f"round_{r}" / "eval_after.json")
        s = ev["summary"]
        record = {
            "round": r,
            "policy_step": trained["from_step"],
            "handover": _rate(escalated, len(rows)),
            "autonomous_success": _rate(autonomous, len(rows)),
            "resolved_by_operator": sum(row["state"] == "resolved_by_operator" for row in rows),
            # what sim truth says at each recovery's end (rows from before it was kept: None)
            "truth_standing": truth_standing(rows),
            "escalation_stages": {
                st: sum(row["escalation_stage"] == st for row in rows)
                for st in ("pick", "press", "place")
            },
            "interventions": len(files),
            "added": added,
            "trained": trained,
            "eval_before": base_eval["summary"]["total"] if r == 0 else None,
            "eval_after": {**s["total"], "trials": s["trials"], "stages": {
                st: s["stages"][st]["rate"] for st in ("pick", "press", "place")}},
            "eval_seeds": [req.eval_seed, req.eval_seed + req.eval_trials - 1],
            "checkpoint_after": str(checkpoint_of(run).resolve()),
        }  # fmt: skip
        _append(records_file, record)
        records[r] = record
        echo(
            f"round {r}: handover {escalated}/{len(rows)}, evaluation after "
            f"{100 * s['total']['rate']:.0f}% of {s['trials']}"
        )
    out = [records[r] for r in sorted(records)]
    plot(out, req.out / "flywheel.png")
    return out


def rounds_markdown(records: list[dict]) -> str:
    """The rounds as a markdown table (the CLI's summary and RESULTS.md's section)."""
    from trainer.report import rate_cell, shown

    lines = [
        "| round | handed over | autonomous | resolved by operator | bottle standing at the "
        "end (sim truth) | escalated at pick / press / place | interventions learnt | "
        "frames added | fine-tune (steps, train s) | evaluation after |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        h, a, t, e = r["handover"], r["autonomous_success"], r["trained"], r["eval_after"]
        stages = " / ".join(str(r["escalation_stages"][st]) for st in ("pick", "press", "place"))
        k = r.get("truth_standing")
        standing = "not kept" if k is None else f"{k}/{h['n']}"
        lines.append(
            f"| {r['round']} | {h['k']}/{h['n']}, {rate_cell(h)} | {a['k']}/{a['n']} | "
            f"{r['resolved_by_operator']} | {standing} | {stages} | {r['interventions']} | "
            f"{r['added']['frames']} | {t['from_step']}->{t['to_step']}, {t['train_s']:.0f} | "
            f"{rate_cell(e)} of {e['trials']} |"
        )
    if records and records[0].get("eval_before"):
        first, last = records[0], records[-1]
        lines += [
            "",
            f"Before round 0 the same evaluation gave policy 0 {rate_cell(first['eval_before'])}. "
            f"Evaluation seeds {first['eval_seeds'][0]}-{first['eval_seeds'][1]}, the whole "
            "task, every round on the same ones; recoveries on the flywheel's own block of "
            f"scenes from seed {FLYWHEEL_SEEDS.start}. Last checkpoint: "
            f"`{shown(last['checkpoint_after'])}`.",
        ]
    return "\n".join(lines)


def flywheel_section(folder: Path, doc_dir: Path) -> str:
    """RESULTS.md's flywheel section from a flywheel folder (its rounds and plot)."""
    records = sorted(_jsonl(folder / "rounds.jsonl"), key=lambda r: r["round"])
    png = folder / "flywheel.png"
    rel = os.path.relpath(png, doc_dir)
    parts = ["## The handover flywheel", "", rounds_markdown(records)]
    if png.is_file():
        parts += ["", f"![The flywheel's rounds]({rel})"]
    return "\n".join(parts)


def plot(records: list[dict], png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rounds = [r["round"] for r in records]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ho = [100 * r["handover"]["rate"] for r in records]
    lo = [100 * (r["handover"]["rate"] - r["handover"]["ci95"][0]) for r in records]
    hi = [100 * (r["handover"]["ci95"][1] - r["handover"]["rate"]) for r in records]
    ax.bar(rounds, ho, yerr=[lo, hi], color="#d9822b", alpha=0.8, capsize=4,
           label="recoveries handed over (policy of the round)")  # fmt: skip
    xs = [-0.5] + [r + 0.5 for r in rounds]
    first = records[0]["eval_before"]
    ev = [first] + [r["eval_after"] for r in records]
    ys = [100 * e["rate"] for e in ev]
    err = [
        [100 * (e["rate"] - e["ci95"][0]) for e in ev],
        [100 * (e["ci95"][1] - e["rate"]) for e in ev],
    ]
    ax.errorbar(xs, ys, yerr=err, color="#1f3b73", marker="o", capsize=4,
                label="evaluation success (fixed seeds), after the round's fine-tune")  # fmt: skip
    ax.set_xticks(rounds)
    ax.set_xlabel("flywheel round")
    ax.set_ylabel("%")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
