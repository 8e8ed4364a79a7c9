"""Simulated evaluation: a checkpoint through the policy server on the lockstep sim robot.

Each trial: reset the scenario from its seed, claim control for the policy, start it
in lockstep, and judge with the ground-truth stage judge until success, failure or
the time limit; the supervisor's stage detectors run beside it on the same ticks, so
their escalation decision can be compared with the truth. Trials use seeds
seed, seed+1, ... so two checkpoints meet identical scenarios. With workers > 1 that
many sim robots run trials side by side (one lockstep clock each, one policy server):
a lockstep trial is a chain of waits between processes, so a second chain fills the
idle time; a trial's outcome depends only on its seed, not on which robot ran it.

From a stage (`from_stage` press or place): the scripted operator first does the
stages before it through the normal VR path (its own teleop bridge per robot, the
operator's style drawn from the seed), ends its session so the bridge lets go of the
robot, which holds the bottle; then the policy claims control and is started, as in
any handback, and the judge and the detectors score only what is left. A trial whose
lead-in the operator itself did not finish is kept, marked, and left out of the rates.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.launcher import Launcher
from deploy.stack import (
    free_port,
    policy_service,
    router_service,
    sim_service,
    stack_env,
    teleop_service,
)
from schemas import (
    JointCommand,
    JointState,
    PolicyState,
    PolicyStatus,
    SimResetReply,
    SimResetRequest,
    SimTruth,
    Stage,
    Wrench,
    keys,
)
from services.fabric import LivelinessWatcher, TypedSubscriber, ZenohSettings, open_session, query
from services.policy_drive import PolicyDrive
from services.stages import StageTracker, TickObservation
from sim_robot.judge import StageJudge, end_state
from trainer.report import training_record
from trainer.stats import wilson

log = logging.getLogger(__name__)
STAGES = [s.value for s in Stage]


@dataclass
class EvalRequest:
    checkpoint: Path
    split: str = "trained"
    trials: int = 50
    seed: int = 0
    max_sim_s: float = 45.0
    robot_id: str = "ghost-01"
    connect: str | None = None  # a running stack (router endpoint); default: start one
    log_dir: Path | None = None
    workers: int = 1  # sim robots running trials side by side (own stack only)
    from_stage: str | None = None  # press | place: the operator does the stages before it
    variation: str = "store"  # the scenes' store variation (sim_robot/variation.py), or none
    # wanted: the robots render only the camera samples the policy reads (those of the
    # ticks it infers on: the same images, fewer renders); all: every sample, as recorded
    lockstep_images: str = "wanted"
    # CPU threads per inference; None: the cores shared out among the workers' robots,
    # whose inferences run at the same time (on 2 cores, 2 workers: one thread each,
    # 0.22 against 0.30 CPU s a chunk with two; the chunk is bit for bit the same)
    policy_threads: int | None = None
    # live: the robot's wrench; mean: FTACT reads its training data's mean wrench instead,
    # the closed-loop ablation of force feedback (policy server's wrench_input)
    wrench_input: str = "live"

    def robot_ids(self) -> list[str]:
        if self.workers == 1:
            return [self.robot_id]
        return [f"{self.robot_id}-w{k}" for k in range(1, self.workers + 1)]


def lead_in(operator, seed: int, stage: Stage) -> tuple[bool, float]:
    """The operator does the stages before `stage` and lets go: (done, wall seconds)."""
    from services.teleop.scripted import Outcome

    t0 = time.monotonic()
    operator.reseed(seed)
    outcome = operator.episode(stop_at=stage.value)
    return outcome == Outcome.SUCCESS, time.monotonic() - t0


def run_trial(
    z,
    rid: str,
    checkpoint: str,
    seed: int,
    split: str,
    max_sim_s: float,
    cancel: threading.Event | None = None,
    from_stage: Stage = Stage.PICK,
    variation: str = "store",
    operator=None,
) -> dict:
    """One judged trial. A policy that stops itself (invalid chunks, a failing model)
    ends the trial as a failure of the policy; a robot that stops ticking, or a trial
    taking 10x its sim time in wall time, is an error of the set-up and raises."""
    reply = query(
        z,
        keys.sim_reset(rid),
        SimResetRequest(seed=seed, split=split, variation=variation),
        SimResetReply,
        timeout=30.0,
    )
    if not reply.ok:
        raise RuntimeError(f"reset failed: {reply.reason}")
    lead = None
    if from_stage != Stage.PICK:
        time.sleep(0.2)  # the operator's eyes: a truth sample of the new scene
        done, lead_s = lead_in(operator, seed, from_stage)
        lead = {"from_stage": from_stage.value, "lead_in_wall_s": round(lead_s, 2)}
        if not done:
            return {
                "seed": seed,
                "robot": rid,
                "operator_failed": True,
                "success": False,
                "stages": {st: None for st in STAGES},
                "failure": f"the operator did not finish the stages before {from_stage.value}",
                **lead,
            }
    latest: dict = {}

    def keep(name):
        def handler(msg, _key):
            latest[name] = msg

        return handler

    joints = TypedSubscriber(z, keys.joints(rid), JointState, handler="queue", capacity=100_000)
    truth = TypedSubscriber(z, keys.sim_truth(rid), SimTruth, handler="queue", capacity=100_000)
    subs = [
        joints,
        truth,
        TypedSubscriber(z, keys.wrench(rid), Wrench, keep("wrench")),
        TypedSubscriber(z, keys.cmd_joints(rid), JointCommand, keep("cmd")),
        TypedSubscriber(z, keys.policy_status(rid), PolicyStatus, keep("policy")),
    ]
    judge, tracker = StageJudge(start=from_stage), StageTracker(start=from_stage)
    t0 = last_truth = None
    wall = time.monotonic()
    wall_limit = max(120.0, 10 * max_sim_s)
    policy_error = None
    # from a lead-in, the operator hands over as in a handback (preempting its bridge)
    drive = PolicyDrive(z, rid, checkpoint, lockstep=True, preempt=from_stage != Stage.PICK,
                        stop_timeout_s=5.0)  # fmt: skip
    try:
        with drive:  # claimed and started; stopped and released however the trial ends
            latest.pop("policy", None)  # statuses from before this start are not this run's
            sim_t = 0.0
            while sim_t < max_sim_s and not (cancel and cancel.is_set()):
                got = joints.recv(timeout=2.0)
                if got is None:
                    raise RuntimeError("the robot stopped publishing joint states")
                js = got[0]
                t0 = js.stamp_ns if t0 is None else t0
                sim_t = (js.stamp_ns - t0) / 1e9
                w, cmd = latest.get("wrench"), latest.get("cmd")
                if w is not None and not tracker.done:
                    tracker.update(TickObservation.from_messages(sim_t, js, w, cmd))
                while (tr := truth.recv(timeout=0)) is not None:
                    judge.update(tr[0])
                    last_truth = tr[0]
                if judge.result.failure or judge.result.success:
                    break
                status = latest.get("policy")
                if status is not None and status.state == PolicyState.ERROR:
                    policy_error = status.error or "policy error"
                    break
                if time.monotonic() - wall > wall_limit:
                    raise RuntimeError(
                        f"trial {seed} on {rid} passed {wall_limit:.0f} s of wall time"
                    )
    finally:
        for s in subs:
            s.close()
    result = judge.result
    status = latest.get("policy")
    failure = result.failure or (f"policy stopped: {policy_error}" if policy_error else None)
    return {
        "seed": seed,
        "robot": rid,
        "success": result.success,
        "stages": dict(result.stages),
        "failure": failure or (None if result.success else "time limit"),
        "sim_s": round(sim_t, 3),
        "closest_m": None if result.closest_m is None else round(result.closest_m, 4),
        "first_touch_s": result.first_touch_s,
        "first_hold_s": result.first_hold_s,
        "held_tilt_min_deg": None
        if result.held_tilt_min_deg is None
        else round(result.held_tilt_min_deg, 1),
        # where the bottle is when the trial stops (the judge's stages need Press upright in
        # the grasp first; this says whether it ended standing anyway)
        "end": None if last_truth is None else end_state(last_truth),
        "wall_s": round(time.monotonic() - wall, 2),
        "escalated": tracker.failure is not None,
        "escalation_stage": tracker.failure.stage.value if tracker.failure else None,
        "escalation_reason": tracker.failure.reason if tracker.failure else None,
        "detected": dict(tracker.confirmed),
        "policy_chunks": status.chunks if status else None,  # as of its last status
        "inference_p50_ms": status.latency_p50_ms if status else None,
        **(lead or {}),
    }


def summarize(trials: list[dict]) -> dict:
    """Rates over the trials the policy got; a from-stage trial whose lead-in the
    operator did not finish is counted apart (`operator_failed`)."""
    lost = [t for t in trials if t.get("operator_failed")]
    trials = [t for t in trials if not t.get("operator_failed")]
    n = len(trials)
    stages = {}
    for st in STAGES:
        k = sum(t["stages"][st] is not None for t in trials)
        lo, hi = wilson(k, n)
        times = [t["stages"][st] for t in trials if t["stages"][st] is not None]
        stages[st] = {
            "success": k,
            "rate": k / n if n else 0.0,
            "ci95": [lo, hi],
            "mean_time_s": float(np.mean(times)) if times else None,
        }
    total = sum(t["success"] for t in trials)
    lo, hi = wilson(total, n)
    failed = [not t["success"] for t in trials]
    esc = [t["escalated"] for t in trials]
    no_pick = [t for t in trials if t["stages"]["pick"] is None]
    closest = [t["closest_m"] for t in no_pick if t.get("closest_m") is not None]
    no_press = [
        t for t in trials if t["stages"]["pick"] is not None and t["stages"]["press"] is None
    ]
    turned = [t["held_tilt_min_deg"] for t in no_press if t.get("held_tilt_min_deg") is not None]
    ends = [t.get("end") for t in trials]
    standing = sum(bool(e and e["standing"]) for e in ends)
    return {
        "trials": n,
        "stages": stages,
        "pick_failures": {  # how far the trials without a Pick got
            "trials": len(no_pick),
            "closest_m_median": float(np.median(closest)) if closest else None,
            "touched": sum(t.get("first_touch_s") is not None for t in no_pick),
            "held": sum(t.get("first_hold_s") is not None for t in no_pick),
        },
        "press_failures": {  # how far the bottle turned in the grasp when Press failed
            "trials": len(no_press),
            "held_tilt_min_deg_median": float(np.median(turned)) if turned else None,
        },
        "total": {"success": total, "rate": total / n if n else 0.0, "ci95": [lo, hi]},
        # the outcome by whatever route: the bottle standing, untouched, when the trial
        # stopped (None: trials from before it was recorded)
        "ended_standing": None
        if not n or None in ends
        else {"success": standing, "rate": standing / n, "ci95": list(wilson(standing, n))},
        # no escalation and no standing bottle: a miss, or a fall (it ends the trial at once)
        "quiet_and_not_standing": None
        if None in ends
        else sum(not t["escalated"] and not t["end"]["standing"] for t in trials),
        "operator_failed": len(lost),
        "escalation_vs_truth": {
            "escalated_and_failed": sum(e and f for e, f in zip(esc, failed, strict=True)),
            "escalated_but_succeeded": sum(e and not f for e, f in zip(esc, failed, strict=True)),
            "missed_failure": sum(f and not e for e, f in zip(esc, failed, strict=True)),
            "quiet_and_succeeded": sum(not e and not f for e, f in zip(esc, failed, strict=True)),
        },
    }


def operator_for(z, rid: str):
    """The scripted operator that does a from-stage trial's lead-in on robot `rid`."""
    from services.teleop.scripted import ScriptedOperator
    from services.teleop.settings import TeleopSettings

    return ScriptedOperator(TeleopSettings(robot_id=rid, operator="scripted-lead-in"), z)


def run_trials(
    z,
    req: EvalRequest,
    progress=None,
    done: dict[int, dict] | None = None,
    missing: Callable[[], str | None] | None = None,
):
    """Seeds seed..seed+trials-1 shared out to the robots, less those already done (a
    resumed evaluation); results in seed order. The first trial error, or a stack part
    that `missing()` names as gone, ends them all at once: the robots' threads are
    daemons, so none is waited for in a query to a process that is no longer there."""
    checkpoint = str(Path(req.checkpoint).resolve())
    wanted = range(req.seed, req.seed + req.trials)
    results = {s: t for s, t in (done or {}).items() if s in wanted}
    seeds = iter([s for s in wanted if s not in results])
    lock, failed = threading.Lock(), threading.Event()
    errors: list[BaseException] = []

    from_stage = Stage(req.from_stage) if req.from_stage else Stage.PICK

    def worker(rid: str) -> None:
        op = operator_for(z, rid) if from_stage != Stage.PICK else None
        try:
            trials_on(rid, op)
        finally:
            if op is not None:
                op.close()

    def trials_on(rid: str, op) -> None:
        while not failed.is_set():
            with lock:
                seed = next(seeds, None)
            if seed is None:
                return
            try:
                trial = run_trial(
                    z,
                    rid,
                    checkpoint,
                    seed,
                    req.split,
                    req.max_sim_s,
                    failed,
                    from_stage,
                    req.variation,
                    op,
                )
            except BaseException as err:  # noqa: BLE001 - handed to the main thread
                with lock:
                    errors.append(err)
                failed.set()
                return
            if failed.is_set():  # cut short because another robot failed: not a result
                return
            with lock:
                results[seed] = trial
                if progress:
                    progress(trial)

    threads = [
        threading.Thread(target=worker, args=(rid,), daemon=True, name=f"trial-{rid}")
        for rid in req.robot_ids()
    ]
    for th in threads:
        th.start()
    try:
        while alive := [th for th in threads if th.is_alive()]:
            alive[0].join(0.5)
            if errors:
                raise errors[0]
            gone = missing() if missing else None
            if gone:
                raise RuntimeError(f"{gone} went away")
        if errors:
            raise errors[0]
    finally:  # Ctrl-C or SIGTERM included: stop the other robots' trials
        failed.set()
    return [results[s] for s in sorted(results)]


def evaluate(req: EvalRequest, progress=None, done: dict[int, dict] | None = None) -> dict:
    """Start a stack (or use req.connect), run the trials not in done, judge them all."""
    if req.workers < 1:
        raise ValueError("workers must be >= 1")
    if req.connect is not None and req.workers != 1:
        raise ValueError("workers > 1 needs its own stack (no --connect)")
    if req.connect is not None and req.wrench_input != "live":
        raise ValueError("a wrench ablation needs its own stack (no --connect)")
    log_dir = req.log_dir or Path("runs/eval_logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    endpoint = req.connect or f"tcp/127.0.0.1:{free_port()}"
    rids = req.robot_ids()
    ckpt_dir = Path(req.checkpoint).resolve()
    services = []
    threads = req.policy_threads or max(1, (os.cpu_count() or 2) // req.workers)
    if req.connect is None:  # a stack of its own; its server serves only this checkpoint
        services.append(router_service(endpoint))
        for rid in rids:
            services.append(sim_service(rid, "lockstep", req.seed, split=req.split,
                                        variation=req.variation,
                                        lockstep_images=req.lockstep_images))  # fmt: skip
            if req.from_stage:  # the lead-in's VR path: a teleop bridge per robot
                services.append(teleop_service(rid))
        services.append(policy_service([str(ckpt_dir)], threads, req.wrench_input))
    launcher = Launcher(services, log_dir, env=stack_env(services, endpoint), restart=False,
                        on_event=lambda name, text: log.debug("%s: %s", name, text))  # fmt: skip
    z = None
    try:
        launcher.start(ready_timeout_s=120)
        z = open_session(ZenohSettings(connect=[endpoint]))
        watcher = LivelinessWatcher(z)
        expected = [("sim_robot", rid) for rid in rids] + [("policy_server", "policy-server")]
        if req.from_stage:
            expected += [("teleop", rid) for rid in rids]
        for kind, ident in expected:
            if not watcher.wait_for(kind, ident, timeout=120):
                raise RuntimeError(f"{kind} {ident} did not come up (logs in {log_dir})")

        def missing() -> str | None:
            gone = [f"{k} {i}" for k, i in expected if not watcher.is_alive(k, i)]
            return f"{', '.join(gone)} (logs in {log_dir})" if gone else None

        trials = run_trials(z, req, progress, done, missing)
    finally:
        if z is not None:  # its callback threads would keep the interpreter from exiting
            z.close()
        launcher.stop()
    return {
        "checkpoint": str(Path(req.checkpoint).resolve()),
        "training": training_record(str(Path(req.checkpoint).resolve())),
        "split": req.split,
        "seed": req.seed,
        "max_sim_s": req.max_sim_s,
        "from_stage": req.from_stage,
        "variation": req.variation,
        "workers": req.workers,
        "lockstep_images": req.lockstep_images,
        "wrench_input": req.wrench_input,
        "policy_threads": threads if req.connect is None else None,
        "trials_resumed": sum(t["seed"] in (done or {}) for t in trials),
        "summary": summarize(trials),
        "trials": trials,
    }
