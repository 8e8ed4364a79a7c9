"""Policy server on CPU in realtime: command stream while inference runs, vs raw lerobot.

    ./pnr py -m benchmarks.bench_policy [--preset small] [--seconds 20] [--runs 10]
        [--inference-nice 0,5] [--control-rt 0,10]

A checkpoint of the preset's model shape (trained 1 step on a synthetic dataset at
the preset's image size: timing does not depend on the weights) drives a realtime
sim robot with both cameras through a router. Measured at a subscriber: command
period p50/p99 and the longest gap, observation-to-command latency (JointState
arrival to the arrival of the command answering that tick). The server's own
inference latency (PolicyStatus) is compared with raw lerobot predict_action_chunk
(+ its processors) on the same checkpoint in this process. Before that, the server's
own inference path (JPEG decode and resize, observation, processors, predict, checks)
runs stage by stage in this process, alternated chunk by chunk with raw lerobot on
the same tensors: the like-for-like ratio, with the machine's load the same for both.
Stage-detector cost per tick is timed on a recorded episode when --episode is given.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import schemas as s
from recorder.convert import ConvertOptions, convert
from schemas import keys
from services.fabric import TypedSubscriber, ZenohSettings, open_session, query
from tests import synthetic_episode as syn
from tests.conftest import ROOT, free_port, spawn, stop
from trainer.presets import PRESETS

RID = "ghost-01"


def synthetic_dataset(
    work: Path, image_size: tuple[int, int], episodes: int = 2, seconds: float = 2.0, name="ds"
) -> Path:
    """A dataset of synthetic episodes at this image size (timing ignores the content)."""
    srcs = [
        syn.write_episode(work / f"{name}_ep{i}.mcap", seconds, seed=i) for i in range(episodes)
    ]
    convert(srcs, ConvertOptions(out=work / name, image_size=image_size, progress=False))
    return work / name


def make_checkpoint(work: Path, preset: str) -> Path:
    """A checkpoint of the preset's shape: 1 training step at batch 2."""
    work.mkdir(parents=True, exist_ok=True)
    synthetic_dataset(work, PRESETS[preset].image_size)
    cmd = [
        sys.executable,
        "-m",
        "trainer",
        "train",
        "--dataset",
        str(work / "ds"),
        "--variant",
        "ftact",
        "--preset",
        preset,
        "--out",
        str(work / "run"),
        "--steps",
        "1",
        "--batch-size",
        "2",
    ]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return work / "run" / "checkpoints" / "last" / "pretrained_model"


def raw_predict(
    ckpt: Path, n: int, device: str = "cpu", threads: int | None = 2, warmup: int = 2
) -> np.ndarray:
    """lerobot alone: preprocessor + predict_action_chunk + postprocessor, ms per chunk.

    Inputs are zeros for the state and random images of the checkpoint's shapes.
    """
    import torch
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    if threads:
        torch.set_num_threads(threads)
    pol = ACTPolicy.from_pretrained(ckpt)
    pol.config.device = device
    pol.to(device).eval()
    pre, post = make_pre_post_processors(
        pol.config,
        pretrained_path=str(ckpt),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    state = pol.config.input_features["observation.state"].shape[0]
    obs = {"observation.state": torch.zeros(state), "task": "x"}
    for key, f in pol.config.input_features.items():
        if key.startswith("observation.images."):
            obs[key] = torch.rand(*f.shape)
    out = []
    for _ in range(n + warmup):
        t = time.perf_counter()
        with torch.inference_mode():
            post(pol.predict_action_chunk(pre(dict(obs))))
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        out.append((time.perf_counter() - t) * 1e3)
    return np.array(out[warmup:])


def camera_jpegs() -> dict[str, bytes]:
    """A gripper frame (480x640) and a head panorama (480x1280) as the robot sends them:
    a real scene through the render workers' own render_jpeg (q85)."""
    import mujoco

    from sim_robot.physics import GhostSim
    from sim_robot.render import HEIGHT, STREAMS, WIDTH, render_jpeg
    from sim_robot.scenario import generate

    sim = GhostSim(generate(1, "trained"))
    mujoco.mj_forward(sim.model, sim.data)
    with mujoco.Renderer(sim.model, HEIGHT, WIDTH) as r:
        return {stream: render_jpeg(r, sim.data, cams, 85) for stream, cams in STREAMS.items()}


def server_path(ckpt: Path, n: int, threads: int = 2, warmup: int = 2) -> dict[str, np.ndarray]:
    """The server's inference path (services.policy_server.checkpoint.LoadedPolicy) stage
    by stage, alternated with raw lerobot on the same preprocessed-to-be tensors in this
    process, so both meet the same machine load, each going first in every other pair:
    ms per chunk for each stage."""
    import torch

    from services.policy_server.checkpoint import LoadedPolicy, Observation
    from services.policy_server.chunks import check_chunk

    torch.set_num_threads(threads)
    pol = LoadedPolicy(ckpt, "cpu")
    jpegs = camera_jpegs()
    obs = Observation(tick=0, joints=[0.0] * 10, force=[0.0] * 3, torque=[0.0] * 3, images={})
    names = ("decode + observation", "preprocess", "predict_action_chunk", "postprocess",
             "chunk checks", "server total", "raw lerobot")  # fmt: skip
    out: dict[str, list[float]] = {k: [] for k in names}
    lo, hi = np.full(10, -10.0), np.full(10, 10.0)

    def server() -> list[float]:
        # new bytes objects: a new frame, so the decode cache misses as it does per chunk
        obs.images = {c: bytes(bytearray(b)) for c, b in jpegs.items()}
        t = [time.perf_counter()]
        with torch.inference_mode():
            batch = pol.batch(obs)
            t.append(time.perf_counter())
            pre = pol.pre(batch)
            t.append(time.perf_counter())
            actions = pol.policy.predict_action_chunk(pre)
            t.append(time.perf_counter())
            chunk = pol.post(actions)[0].detach().cpu().numpy().astype(float)
            t.append(time.perf_counter())
        check_chunk(chunk, chunk[0], 10.0, 0.05, lo, hi)
        t.append(time.perf_counter())
        return t

    def raw() -> float:
        r0 = time.perf_counter()
        with torch.inference_mode():  # raw: lerobot alone on the same observation tensors
            pol.post(pol.policy.predict_action_chunk(pol.pre(dict(raw_in))))
        return time.perf_counter() - r0

    obs.images = dict(jpegs)
    with torch.inference_mode():  # raw's inputs: the same observation's tensors, made once
        raw_in = {k: (v.clone() if hasattr(v, "clone") else v) for k, v in pol.batch(obs).items()}
    for i in range(n + warmup):
        # Whichever of the two runs first in a pair is slower (by 4-8% at the paper size,
        # measured 2026-12-18): the order alternates, so neither side carries it.
        if i % 2 == 0:
            t, r = server(), raw()
        else:
            r = raw()
            t = server()
        if i < warmup:
            continue
        for k, a, b in zip(names[:5], t, t[1:], strict=False):
            out[k].append((b - a) * 1e3)
        out["server total"].append((t[-1] - t[0]) * 1e3)
        out["raw lerobot"].append(r * 1e3)
    return {k: np.array(v) for k, v in out.items()}


def detector_cost(episode: Path) -> np.ndarray:
    from recorder.align import align, load_episode
    from recorder.labels import observations
    from services.stages import StageTracker

    ep = load_episode(episode)
    obs = observations(ep, align(ep))
    tr = StageTracker()
    out = []
    for o in obs:
        t = time.perf_counter()
        tr.update(o)
        out.append((time.perf_counter() - t) * 1e6)
    return np.array(out)


def realtime_run(z, ckpt: Path, seconds: float) -> dict:
    """Start the checkpoint on the realtime robot, time its command stream, stop it."""
    arrivals: dict[str, list[tuple[float, int | None]]] = {"js": [], "cmd": []}
    lock = threading.Lock()

    def on(kind):
        def handler(msg, _key):
            with lock:
                arrivals[kind].append((time.monotonic(), msg.tick))

        return handler

    subs = [
        TypedSubscriber(z, keys.joints(RID), s.JointState, on("js")),
        TypedSubscriber(z, keys.cmd_joints(RID), s.JointCommand, on("cmd")),
    ]
    status = TypedSubscriber(z, keys.policy_status(RID), s.PolicyStatus, handler="latest")
    late: list[float] = []  # the robot's own p99 lateness of its joint publication, 1 Hz
    robot = TypedSubscriber(
        z, keys.status(RID), s.RobotStatus,
        lambda m, _k: m.loop_late_p99_ms is not None and late.append(m.loop_late_p99_ms),
    )  # fmt: skip
    claim = s.ControlRequest(action="claim", client_id=keys.policy_client_id(RID), source="policy")
    assert query(z, keys.control(RID), claim, s.ControlReply, timeout=5).ok
    rep = query(
        z,
        keys.policy_run(RID),
        s.PolicyRunRequest(action="start", robot_id=RID, checkpoint=str(ckpt)),
        s.PolicyRunReply,
        timeout=60,
    )
    assert rep.ok, rep.reason
    time.sleep(3.0)  # warm-up: first chunks, JIT paths
    with lock:
        arrivals["js"].clear()
        arrivals["cmd"].clear()
        late.clear()
    time.sleep(seconds)
    st = status.recv(timeout=3)[0]
    query(z, keys.policy_run(RID), s.PolicyRunRequest(action="stop", robot_id=RID),
          s.PolicyRunReply, timeout=10)  # fmt: skip
    for sub in [*subs, status, robot]:
        sub.close()
    with lock:
        cmd = np.array([t for t, _ in arrivals["cmd"]])
        js_t = np.array([t for t, _ in arrivals["js"]])
        js = {tick: t for t, tick in arrivals["js"]}
        lat = np.array([t - js[tick] for t, tick in arrivals["cmd"] if tick in js]) * 1e3
    period = np.diff(cmd) * 1e3
    # Whose stall is a command gap: a command answers a joint state, so a gap in the
    # joint states reaching this process (the robot's loop, the router, this process)
    # shows as a command gap too; the rest is the policy server's.
    js_period = np.diff(js_t) * 1e3
    upstream = 0
    for i in np.flatnonzero(period > 40):
        t0, t1 = cmd[i], cmd[i + 1]
        inside = (js_t[1:] > t0) & (js_t[:-1] < t1)
        upstream += bool((js_period[inside] > 40).any())
    return {
        "period": period, "lat": lat, "status": st, "commands": len(cmd),
        "js_period": js_period, "gaps": int((period > 40).sum()), "upstream": upstream,
        "robot_late_p99": max(late, default=float("nan")),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="small", choices=list(PRESETS))
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each realtime run")
    ap.add_argument("--runs", type=int, default=1, help="realtime runs (spread across them)")
    ap.add_argument("--chunks", type=int, default=30, help="chunks timed in the breakdown")
    ap.add_argument("--checkpoint", type=Path, help="default: the preset's shape, 1 step")
    ap.add_argument("--episode", type=Path, help="a recorded episode for the detector timing")
    ap.add_argument(
        "--inference-nice",
        default="5",
        help="the server's inference_nice; a list (0,5) alternates the runs between them",
    )
    ap.add_argument(
        "--control-rt",
        default="0",
        help="the server's control_rt_priority (SCHED_FIFO of the 50 Hz path; 0 off); a list "
        "(0,10) alternates the runs between them",
    )
    args = ap.parse_args()
    nices = [int(v) for v in args.inference_nice.split(",")]
    rts = [int(v) for v in args.control_rt.split(",")]
    work = Path(tempfile.mkdtemp(prefix="bench_policy_"))
    procs = []
    try:
        ckpt = args.checkpoint or make_checkpoint(work, args.preset)
        size = PRESETS[args.preset].image_size
        print(
            f"machine: {platform.node()} {platform.machine()}, preset {args.preset} "
            f"({size[0]}x{size[1]}), checkpoint {ckpt}"
        )
        # 1. the server's own path vs raw lerobot, alternated in this process
        bd = server_path(ckpt, args.chunks)
        print(f"\nInference path, {args.chunks} chunks alternated with raw lerobot (ms):")
        print("| stage | p50 | p99 |\n|---|---|---|")
        for k, v in bd.items():
            print(f"| {k} | {np.percentile(v, 50):.2f} | {np.percentile(v, 99):.2f} |")
        ratio = bd["server total"] / bd["raw lerobot"]
        print(
            f"server path / raw lerobot per chunk: p50 {np.percentile(ratio, 50):.3f}x, "
            f"p99 {np.percentile(ratio, 99):.3f}x; of p50 totals "
            f"{np.percentile(bd['server total'], 50) / np.percentile(bd['raw lerobot'], 50):.3f}x"
        )
        # 2. the server process on a realtime robot rendering both cameras
        router = f"tcp/127.0.0.1:{free_port()}"
        procs.append(spawn("-m", "deploy", "router", "--listen", router, ready="ready"))
        procs.append(
            spawn(
                "-m", "sim_robot", "--connect", router, "--scenario", "1", ready="ready", timeout=90
            )
        )
        z = open_session(ZenohSettings(connect=[router]))
        runs, server, server_cfg = [], None, None
        for i in range(args.runs):
            cfg = (nices[i % len(nices)], rts[i % len(rts)])
            if cfg != server_cfg:  # one server at a time answers the robot's policy key
                if server is not None:
                    stop(server)
                os.environ["PNR_POLICY_INFERENCE_NICE"] = str(cfg[0])
                os.environ["PNR_POLICY_CONTROL_RT_PRIORITY"] = str(cfg[1])
                server = spawn("-m", "services.policy_server", "--connect", router,
                               ready="ready", timeout=90)  # fmt: skip
                server_cfg = cfg
            runs.append({**realtime_run(z, ckpt, args.seconds), "nice": cfg[0], "rt": cfg[1]})
        stop(server)
        raw = raw_predict(ckpt, 28)
        print(f"\nRealtime, both cameras rendering: {args.runs} runs of {args.seconds:.0f} s")
        print(
            "| run | inference nice | control rt | period p50 | p99 | longest gap "
            "| gaps > 40 ms (in the joint states too) "
            "| longest joint-state gap | robot's lateness p99 (max) | obs to cmd p50 | p99 "
            "| server inference p50 | p99 | chunks | late ticks | invalid |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for i, r in enumerate(runs, 1):
            p, lat, st = r["period"], r["lat"], r["status"]
            print(
                f"| {i} | {r['nice']} | {r['rt']} | {np.percentile(p, 50):.1f} | "
                f"{np.percentile(p, 99):.1f} | "
                f"{p.max():.1f} | {r['gaps']} ({r['upstream']}) | {r['js_period'].max():.1f} | "
                f"{r['robot_late_p99']:.1f} | {np.percentile(lat, 50):.2f} | "
                f"{np.percentile(lat, 99):.2f} | {st.latency_p50_ms:.1f} | "
                f"{st.latency_p99_ms:.1f} | {st.chunks} | {st.late_ticks} | {st.invalid_outputs} |"
            )
        for nice, rt in sorted({(r["nice"], r["rt"]) for r in runs}):
            mine = [r for r in runs if (r["nice"], r["rt"]) == (nice, rt)]
            gaps = np.array([r["period"].max() for r in mine])
            print(
                f"inference nice {nice}, control rt {rt}: longest command gap over the runs: min "
                f"{gaps.min():.1f}, median {np.median(gaps):.1f}, max {gaps.max():.1f} ms; runs "
                f"with a gap > 40 ms: {int((gaps > 40).sum())} of {len(mine)}; gaps > 40 ms "
                f"{sum(r['gaps'] for r in mine)} ({sum(r['upstream'] for r in mine)} upstream)"
            )
        inf = np.array([r["status"].latency_p50_ms for r in runs])
        print(
            f"server inference p50 over the runs: min {inf.min():.1f}, median "
            f"{np.median(inf):.1f}, max {inf.max():.1f} ms; raw lerobot beside the robot "
            f"(after the runs): p50 {np.percentile(raw, 50):.1f} ms, p99 "
            f"{np.percentile(raw, 99):.1f}; ratio of medians "
            f"{np.median(inf) / np.percentile(raw, 50):.2f}x"
        )
        if args.episode:
            us = detector_cost(args.episode)
            print(
                f"stage detector update: p50 {np.percentile(us, 50):.0f} us, "
                f"p99 {np.percentile(us, 99):.0f} us per tick ({len(us)} ticks)"
            )
        z.close()
    finally:
        for p in reversed(procs):
            stop(p)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
