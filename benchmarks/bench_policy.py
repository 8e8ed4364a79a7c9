"""Policy server on CPU in realtime: command stream while inference runs, vs raw lerobot.

    ./pnr py -m benchmarks.bench_policy [--preset small] [--seconds 20]

A checkpoint of the preset's model shape (trained 1 step on a synthetic dataset at
the preset's image size: timing does not depend on the weights) drives a realtime
sim robot with both cameras through a router. Measured at a subscriber: command
period p50/p99 and the longest gap, observation-to-command latency (JointState
arrival to the arrival of the command answering that tick). The server's own
inference latency (PolicyStatus) is compared with raw lerobot predict_action_chunk
(+ its processors) on the same checkpoint in this process. Stage-detector cost per
tick is timed on a recorded episode when --episode is given.
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="small", choices=list(PRESETS))
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--episode", type=Path, help="a recorded episode for the detector timing")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_policy_"))
    procs = []
    try:
        ckpt = make_checkpoint(work, args.preset)
        router = f"tcp/127.0.0.1:{free_port()}"
        procs.append(spawn("-m", "deploy", "router", "--listen", router, ready="ready"))
        procs.append(
            spawn(
                "-m", "sim_robot", "--connect", router, "--scenario", "1", ready="ready", timeout=90
            )
        )
        procs.append(
            spawn("-m", "services.policy_server", "--connect", router, ready="ready", timeout=90)
        )
        z = open_session(ZenohSettings(connect=[router]))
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
        claim = s.ControlRequest(
            action="claim", client_id=keys.policy_client_id(RID), source="policy"
        )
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
        time.sleep(args.seconds)
        st = status.recv(timeout=3)[0]
        query(
            z,
            keys.policy_run(RID),
            s.PolicyRunRequest(action="stop", robot_id=RID),
            s.PolicyRunReply,
            timeout=10,
        )
        for sub in subs:
            sub.close()
        with lock:
            cmd = np.array([t for t, _ in arrivals["cmd"]])
            js = {tick: t for t, tick in arrivals["js"]}
            lat = [t - js[tick] for t, tick in arrivals["cmd"] if tick in js]
        period = np.diff(cmd) * 1e3
        raw = raw_predict(ckpt, 28)
        print(
            f"machine: {platform.node()} {platform.machine()}, preset {args.preset} "
            f"({PRESETS[args.preset].image_size[0]}x{PRESETS[args.preset].image_size[1]}), "
            f"{args.seconds:.0f} s realtime with both cameras"
        )
        print("| measure | p50 | p99 | max |")
        print("|---|---|---|---|")
        print(
            f"| command period (ms) | {np.percentile(period, 50):.1f} | "
            f"{np.percentile(period, 99):.1f} | {period.max():.1f} |"
        )
        lat_ms = np.array(lat) * 1e3
        print(
            f"| observation to command (ms) | {np.percentile(lat_ms, 50):.2f} | "
            f"{np.percentile(lat_ms, 99):.2f} | {lat_ms.max():.2f} |"
        )
        print(
            f"| server inference per chunk (ms) | {st.latency_p50_ms:.1f} | "
            f"{st.latency_p99_ms:.1f} | - |"
        )
        print(
            f"| raw lerobot predict_action_chunk + processors (ms) | "
            f"{np.percentile(raw, 50):.1f} | {np.percentile(raw, 99):.1f} | {raw.max():.1f} |"
        )
        print(
            f"\ncommands {len(cmd)} in {args.seconds:.0f} s ({len(cmd) / args.seconds:.1f} Hz), "
            f"chunks {st.chunks}, late ticks {st.late_ticks}, invalid {st.invalid_outputs}; "
            f"server/raw inference p50 ratio {st.latency_p50_ms / np.percentile(raw, 50):.2f}"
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
