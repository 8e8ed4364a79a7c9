"""The operator console on loopback: controller-pose-to-JointCommand latency, camera
frame age at the browser, frames delivered against published, with two browsers open.

    ./pnr py -m benchmarks.bench_console [--seconds 20] [--steps 100]

A router, a realtime sim robot with both cameras, the VR bridge and the console run as
processes; two WebSocket clients speak the page's protocol (one operator drives, one
watches). Latency is a 1 cm step of the controller pose until the first JointCommand
that moves (the bridge answers the robot's 50 Hz ticks, so up to 20 ms of it is waiting
for a tick), against the same step put as VrInput straight on Zenoh (the raw path the
scripted operator uses). Frame age is now minus the frame's sim-state stamp, at each
client and at a raw Zenoh subscriber in this process.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import schemas as s
from schemas import keys
from services.fabric import TypedPublisher, TypedSubscriber, ZenohSettings, open_session
from services.robot_model import ToolIK
from tests.conftest import free_port, spawn, stop
from tests.test_console import OPERATORS, RID, Browser

ORIENT = [0.0, 1.0, 0.0, 0.0]  # any unit quaternion: the clutch uses only its changes


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


class Commands:
    """JointCommands as they leave the bridge, with their arrival times."""

    def __init__(self, z):
        self.cond = threading.Condition()
        self.items: list[tuple[float, np.ndarray]] = []
        self.sub = TypedSubscriber(z, keys.cmd_joints(RID), s.JointCommand, self._on)

    def _on(self, cmd: s.JointCommand, _k: str) -> None:
        with self.cond:
            self.items.append((time.perf_counter(), np.array(cmd.position)))
            self.cond.notify_all()

    def first_move_after(self, t0: float, timeout: float = 1.0) -> float | None:
        end = time.perf_counter() + timeout
        with self.cond:
            base = self.items[-1][1] if self.items else None
            while time.perf_counter() < end:
                for t, q in self.items:
                    if t > t0 and base is not None and np.abs(q - base).max() > 1e-3:
                        return t - t0
                self.cond.wait(0.01)
        return None


def step_latencies(send, cmds: Commands, steps: int) -> list[float]:
    out = []
    for k in range(steps):
        time.sleep(0.25)  # the arm has settled: commands stand still
        t0 = time.perf_counter()
        send(0.01 if k % 2 == 0 else 0.0)
        lat = cmds.first_move_after(t0)
        if lat is not None:
            out.append(lat * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="frame measurement window")
    ap.add_argument("--steps", type=int, default=100, help="pose steps per path")
    args = ap.parse_args()
    router = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="bench_console_"))
    ops = tmp / "operators.txt"
    ops.write_text("".join(f"{n}:{t}\n" for n, t in OPERATORS.items()))
    procs = [spawn("-m", "deploy", "router", "--listen", router, ready="ready")]
    procs.append(spawn("-m", "sim_robot", "--connect", router, "--clock", "realtime",
                       "--scenario", "3", ready="ready", timeout=90))  # fmt: skip
    procs.append(spawn("-m", "services.teleop", "--connect", router, ready="ready", timeout=90))
    procs.append(spawn("-m", "services.console", "--connect", router, "--port", str(port),
                       "--operators-file", str(ops), ready="ready", timeout=90))  # fmt: skip
    z = open_session(ZenohSettings(connect=[router]))
    raw_frames: list[tuple[int, float]] = []  # (camera, age ms)
    lock = threading.Lock()

    def on_raw(img: s.CompressedImage, key: str) -> None:
        age = (time.time_ns() - (img.timestamp.sec * 10**9 + img.timestamp.nsec)) / 1e6
        with lock:
            raw_frames.append((1 if key.endswith("gripper") else 0, age))

    try:
        time.sleep(3.0)
        alice, bob = Browser(port, "alice"), Browser(port, "bob")
        alice.send(type="start")
        alice.wait(lambda e: e["type"] == "control" and e["holder"] == "alice")
        time.sleep(1.5)
        cams = [TypedSubscriber(z, k(RID), s.CompressedImage, on_raw)
                for k in (keys.camera_head, keys.camera_gripper)]  # fmt: skip
        for b in (alice, bob):
            with b.cond:
                b.frames.clear()
                b.frame_ns.clear()
        raw_frames.clear()
        t_start = time.time_ns()
        time.sleep(args.seconds)
        t_end = time.time_ns()
        got = {}
        for name, b in (("alice", alice), ("bob", bob)):
            with b.cond:
                got[name] = list(zip(b.frame_ns, b.frames, strict=True))
        with lock:
            raw = list(raw_frames)
        for c in cams:
            c.close()

        cmds = Commands(z)
        alice_pose = lambda dx: alice.send(type="vr", frame="base", engage=True, trigger=0.0,  # noqa: E731
                                           grip=1.0, pose={"position": [dx, 0.0, 0.0],
                                                           "orientation": ORIENT})  # fmt: skip
        alice_pose(0.0)  # the clutch anchors here
        time.sleep(0.5)
        via_console = step_latencies(alice_pose, cmds, args.steps)
        # the raw path: VrInput with an absolute pose, straight onto teleop/{rid}/vr
        joints = TypedSubscriber(z, keys.joints(RID), s.JointState, handler="latest")
        time.sleep(0.3)
        p0, r0 = ToolIK().tool_pose(np.array(joints.drain().position))
        from services.console.hub import matrix_quat

        vr = TypedPublisher(z, keys.teleop_vr(RID), s.VrInput, express=True)
        raw_pose = lambda dx: vr.put(s.VrInput(  # noqa: E731
            pose={"position": (p0 + [dx, 0, 0]).tolist(), "orientation": matrix_quat(r0)},
            buttons=s.VrButtons(engage=True), grip=1.0, operator="alice"))  # fmt: skip
        keep = threading.Event()

        def hold() -> None:  # the bridge holds when VR input is older than 0.3 s
            while not keep.is_set():
                time.sleep(0.1)

        threading.Thread(target=hold, daemon=True).start()
        raw_pose(0.0)
        time.sleep(0.3)
        direct = step_latencies(raw_pose, cmds, args.steps)
        keep.set()
        alice.send(type="stop", outcome="aborted")
        alice.close()
        bob.close()
    finally:
        z.close()
        for p in reversed(procs):
            stop(p)

    dur = (t_end - t_start) / 1e9
    print(f"\nmachine: {platform.node()} {platform.machine()}, {args.seconds:.0f} s of frames, "
          f"{args.steps} steps per path")  # fmt: skip
    print(
        "| camera | published fps (raw sub) | alice fps | bob fps | age p50/p99 raw ms "
        "| age p50/p99 alice ms | age p50/p99 bob ms |\n|---|---|---|---|---|---|---|"
    )
    for cam, name in ((0, "head"), (1, "gripper")):
        r = [a for c, a in raw if c == cam]
        row = [name, f"{len(r) / dur:.1f}"]
        ages = {}
        for who, frames in got.items():
            mine = [(at, f) for at, f in frames if f[0] == cam]
            row.append(f"{len(mine) / dur:.1f}")
            ages[who] = [(at - int.from_bytes(f[1:9], "big")) / 1e6 for at, f in mine]
        row.append(f"{pct(r, 50):.0f} / {pct(r, 99):.0f}")
        for who in ("alice", "bob"):
            row.append(f"{pct(ages[who], 50):.0f} / {pct(ages[who], 99):.0f}")
        print("| " + " | ".join(row) + " |")
    print("\n| path | steps answered | p50 ms | p99 ms | mean ms |\n|---|---|---|---|---|")
    for name, xs in (("console (WebSocket -> console -> VrInput)", via_console),
                     ("raw VrInput put", direct)):  # fmt: skip
        print(
            f"| {name} | {len(xs)}/{args.steps} | {pct(xs, 50):.1f} | {pct(xs, 99):.1f} "
            f"| {statistics.fmean(xs) if xs else float('nan'):.1f} |"
        )
    if via_console and direct:
        print(
            f"\nratio console/raw: p50 {pct(via_console, 50) / pct(direct, 50):.2f}x, "
            f"p99 {pct(via_console, 99) / pct(direct, 99):.2f}x"
        )


if __name__ == "__main__":
    main()
