"""Simulated robot: render cost, realtime factor and jitter, lockstep throughput.

    ./pnr py -m benchmarks.bench_sim [--seconds 30]

Runs on this machine's software OpenGL (Mesa llvmpipe through EGL). Realtime and
lockstep figures use the real robot process behind a real router, observed by a
plain zenoh-python subscriber.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import threading
import time
from collections import defaultdict

import numpy as np
import zenoh

os.environ.setdefault("MUJOCO_GL", "egl")

import schemas as s  # noqa: E402
from schemas import keys  # noqa: E402
from services.fabric import (  # noqa: E402
    TypedPublisher,
    TypedSubscriber,
    ZenohSettings,
    open_session,
    query,
)
from tests.conftest import free_port, spawn, stop  # noqa: E402

RID = "ghost-01"


def pct(xs, p):
    return float(np.percentile(np.asarray(xs), p))


def render_costs() -> list[tuple[str, float, float]]:
    """Per camera: as configured, and with MuJoCo's defaults (shadows, 4x MSAA)."""
    import cv2
    import mujoco

    from sim_robot.physics import GhostSim
    from sim_robot.scenario import generate

    sim = GhostSim(generate(0))
    defaults = sim.xml.replace(
        'shadowsize="0" offsamples="0"', 'shadowsize="4096" offsamples="4"'
    ).replace('castshadow="false"', 'castshadow="true"')
    rows = []
    for label, xml in (("", sim.xml), (" (MuJoCo defaults: shadows, 4x MSAA)", defaults)):
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        data.qpos[:] = sim.data.qpos
        mujoco.mj_forward(model, data)
        r = mujoco.Renderer(model, 480, 640)
        for cam in ("gripper_cam", "head_left", "head_right"):
            ts, te = [], []
            for _ in range(40):
                t = time.perf_counter()
                r.update_scene(data, cam)
                if not label:
                    for f in (
                        mujoco.mjtRndFlag.mjRND_SHADOW,
                        mujoco.mjtRndFlag.mjRND_REFLECTION,
                        mujoco.mjtRndFlag.mjRND_SKYBOX,
                    ):
                        r.scene.flags[f] = 0
                img = r.render()
                t2 = time.perf_counter()
                cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
                te.append(time.perf_counter() - t2)
                ts.append(t2 - t)
            rows.append(
                (cam + label, statistics.median(ts[5:]) * 1e3, statistics.median(te[5:]) * 1e3)
            )
        r.close()
    return rows


def physics_ratio() -> tuple[float, float]:
    """Ticks/s: GhostSim tick with sensors + truth vs raw mj_step x10 on the same model."""
    import mujoco

    from sim_robot.physics import SUBSTEPS, GhostSim
    from sim_robot.scenario import generate
    from sim_robot.truth import truth_of

    sim = GhostSim(generate(0))
    n = 2000
    t = time.perf_counter()
    for k in range(n):
        sim.step_tick()
        sim.joint_state()
        if k % 5 == 0:
            truth_of(sim, sim.time_ns)
        sim.wrench()
    ours = n / (time.perf_counter() - t)
    m, d = sim.model, sim.data
    t = time.perf_counter()
    for _ in range(n):
        for _ in range(SUBSTEPS):
            mujoco.mj_step(m, d)
    raw = n / (time.perf_counter() - t)
    return ours, raw


def realtime(router: str, seconds: float) -> dict:
    proc = spawn(
        "-m", "sim_robot", "--connect", router, "--scenario", "0", ready="ready", timeout=90
    )
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    z = zenoh.open(conf)
    arrivals = defaultdict(list)
    status = []

    def cb(smp):
        k = str(smp.key_expr)
        arrivals[k].append(time.monotonic())
        if k.endswith("/status"):
            st = json.loads(smp.payload.to_bytes())
            status.append((time.monotonic(), st["sim_time_ns"], st.get("loop_late_p99_ms")))

    try:
        time.sleep(3)
        sub = z.declare_subscriber(f"robot/{RID}/**", cb)
        time.sleep(seconds)
        sub.undeclare()
    finally:
        z.close()
        stop(proc)
    out = {"rates": {}}
    for k, v in sorted(arrivals.items()):
        out["rates"][k.split(f"{RID}/")[1]] = (len(v) - 1) / (v[-1] - v[0])
    periods = np.diff(arrivals[keys.joints(RID)]) * 1e3
    out["joint_period_p50_ms"] = pct(periods, 50)
    out["joint_period_p99_ms"] = pct(periods, 99)
    out["joint_jitter_p99_ms"] = pct(np.abs(periods - 20.0), 99)
    (w0, s0, _), (w1, s1, _) = status[0], status[-1]
    out["realtime_factor"] = (s1 - s0) / 1e9 / (w1 - w0)
    late = [x[2] for x in status if x[2] is not None]
    out["publish_late_p99_ms"] = max(late) if late else float("nan")
    out["publish_late_p99_median_ms"] = statistics.median(late) if late else float("nan")
    return out


def lockstep(router: str, seconds: float, cameras: bool) -> float:
    args = ["--clock", "lockstep", "--scenario", "0"] + ([] if cameras else ["--no-cameras"])
    proc = spawn("-m", "sim_robot", "--connect", router, *args, ready="ready", timeout=90)
    z = open_session(ZenohSettings(connect=[router]))
    try:
        cmd = TypedPublisher(z, keys.cmd_joints(RID), s.JointCommand, drop_when_congested=False)
        done = threading.Event()
        ticks = []

        def on_joints(js: s.JointState, _k: str) -> None:
            ticks.append((time.monotonic(), js.tick))
            cmd.put(
                s.JointCommand(position=js.position, source="policy", sender="bench", tick=js.tick)
            )

        TypedSubscriber(z, keys.joints(RID), s.JointState, on_joints)
        req = s.ControlRequest(action="claim", client_id="bench", source="policy")
        assert query(z, keys.control(RID), req, s.ControlReply, timeout=5).ok
        time.sleep(seconds)
        done.set()
        (t0, k0), (t1, k1) = ticks[len(ticks) // 10], ticks[-1]
        return (k1 - k0) * 0.02 / (t1 - t0)
    finally:
        z.close()
        stop(proc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    print(
        f"# sim benchmark: {platform.machine()}, {os.cpu_count()} cores, "
        f"MUJOCO_GL={os.environ['MUJOCO_GL']}"
    )
    print("\n| camera | render (ms) | JPEG q85 encode (ms) |\n|---|---|---|")
    for cam, rt, je in render_costs():
        print(f"| {cam} | {rt:.1f} | {je:.1f} |")
    ours, raw = physics_ratio()
    print(
        f"\nphysics ticks/s (20 ms tick = 10 x 2 ms steps): GhostSim with sensors and truth "
        f"{ours:.0f}, raw mj_step {raw:.0f}, ratio {raw / ours:.2f}x"
    )
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")
    try:
        rt = realtime(endpoint, args.seconds)
        print(
            f"\nrealtime, all cameras on, {args.seconds:.0f} s: realtime factor "
            f"{rt['realtime_factor']:.3f}; joint period p50 {rt['joint_period_p50_ms']:.2f} ms, "
            f"p99 {rt['joint_period_p99_ms']:.2f} ms, |period - 20 ms| p99 "
            f"{rt['joint_jitter_p99_ms']:.2f} ms (at the subscriber); publish lateness "
            f"p99 per second: median {rt['publish_late_p99_median_ms']:.2f} ms, "
            f"worst {rt['publish_late_p99_ms']:.2f} ms (in the robot process)"
        )
        print("\n| stream | received rate (Hz) |\n|---|---|")
        for k, v in rt["rates"].items():
            print(f"| {k} | {v:.2f} |")
        for cams in (True, False):
            rate = lockstep(endpoint, min(args.seconds, 20.0), cams)
            print(
                f"\nlockstep throughput ({'cameras on' if cams else 'no cameras'}): "
                f"{rate:.2f} sim s per wall s"
            )
    finally:
        stop(router)


if __name__ == "__main__":
    main()
