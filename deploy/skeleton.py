"""The embedded stack as far as it is built: router plus a typed round trip through it.

`deploy demo` grows into the full PnR recovery demo as the other processes land;
until then it proves the fabric every process will use works on this machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass

from rich.console import Console
from rich.table import Table

from schemas import JointState, keys
from services.fabric import (
    LivelinessWatcher,
    TypedPublisher,
    TypedSubscriber,
    ZenohSettings,
    open_session,
)

PENDING = {
    "sim_robot": "issue 3 (MuJoCo Ghost)",
    "services.teleop": "issue 4 (VR teleop, scripted operator)",
    "recorder": "issue 4 (MCAP recorder)",
    "services.policy_server": "issue 7",
    "services.supervisor": "issue 7 (REST recovery)",
}


@dataclass
class SkeletonReport:
    router_ready_s: float
    round_trips: int
    rtt_p50_us: float
    rtt_p99_us: float
    rejected: int


def start_router(endpoint: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "deploy", "router", "--listen", endpoint],
        env=os.environ.copy(),
        stdout=subprocess.PIPE,
        text=True,
    )


def run_skeleton(endpoint: str, n: int = 200) -> SkeletonReport:
    t0 = time.monotonic()
    router = start_router(endpoint)
    try:
        settings = ZenohSettings(connect=[endpoint])
        a, b = open_session(settings), open_session(settings)
        try:
            watcher = LivelinessWatcher(a)
            if not watcher.wait_for("router", "router", timeout=15):
                raise RuntimeError(f"router on {endpoint} did not come up")
            ready = time.monotonic() - t0
            rid = keys.DEFAULT_ROBOT_ID
            got: list[int] = []
            sub = TypedSubscriber(b, keys.joints(rid), JointState, handler="queue")
            pub = TypedPublisher(a, keys.joints(rid), JointState)
            time.sleep(0.3)  # let the declarations propagate through the router
            rtts = []
            for _ in range(n):
                msg = JointState(position=[0.0] * 10, velocity=[0.0] * 10, effort=[0.0] * 10)
                pub.put(msg)
                r = sub.recv(timeout=2.0)
                if r is None:
                    continue
                got.append(r[0].seq)
                rtts.append((time.time_ns() - r[0].stamp_ns) / 1e3)
            rtts.sort()
            report = SkeletonReport(
                router_ready_s=ready,
                round_trips=len(rtts),
                rtt_p50_us=rtts[len(rtts) // 2] if rtts else float("nan"),
                rtt_p99_us=rtts[int(len(rtts) * 0.99)] if rtts else float("nan"),
                rejected=sub.stats.rejected,
            )
            sub.close(), pub.close(), watcher.close()
            return report
        finally:
            a.close()
            b.close()
    finally:
        router.terminate()
        router.wait(timeout=10)


def print_report(report: SkeletonReport, console: Console) -> None:
    table = Table(title="Embedded stack (skeleton)")
    table.add_column("part")
    table.add_column("state")
    table.add_row("zenoh router", f"up in {report.router_ready_s:.2f} s, stopped cleanly")
    table.add_row(
        "typed pub/sub via router",
        f"{report.round_trips} JointState one-way p50 {report.rtt_p50_us:.0f} us, "
        f"p99 {report.rtt_p99_us:.0f} us, rejected {report.rejected}",
    )
    for pkg, why in PENDING.items():
        table.add_row(pkg, f"not built yet: {why}")
    console.print(table)
