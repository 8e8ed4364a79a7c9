"""Typed pub/sub vs raw zenoh-python on the same bytes, and codec cost per message type.

    ./pnr py -m benchmarks.bench_fabric [--quick]

Three processes: a router (`python -m deploy router`), an echo worker and this one,
all on loopback. Latency is a ping-pong round trip (both directions through the
layer under test); throughput is one-way to a counting subscriber in the worker.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import threading
import time
import timeit

import zenoh

import schemas as s
from services.fabric import TypedPublisher, TypedSubscriber, ZenohSettings, open_session
from tests.conftest import free_port, spawn, stop
from tests.samples import all_messages, jpeg_bytes

JOINTS = s.JointState(position=[0.1] * 10, velocity=[0.2] * 10, effort=[0.3] * 10)


def image_message() -> s.CompressedImage:
    return s.CompressedImage.make(time.time_ns(), "gripper", jpeg_bytes(480, 640))


KINDS = {"JointState": s.JointState, "CompressedImage": s.CompressedImage}


def worker(endpoint: str) -> None:
    session = open_session(ZenohSettings(connect=[endpoint]))
    keep = []
    counts = {"raw": 0, **{k: 0 for k in KINDS}}
    raw_pong = session.declare_publisher("bench/raw/pong", congestion_control=_BLOCK)
    keep.append(
        session.declare_subscriber(
            "bench/raw/ping", lambda x: raw_pong.put(x.payload, attachment=x.attachment)
        )
    )

    def raw_sink(_x):
        counts["raw"] += 1

    keep.append(session.declare_subscriber("bench/raw/sink", raw_sink))
    for name, model in KINDS.items():
        for flavour in ("typed",):
            pong = TypedPublisher(
                session, f"bench/{flavour}/{name}/pong", model, drop_when_congested=False
            )
            keep.append(pong)
            keep.append(
                TypedSubscriber(
                    session,
                    f"bench/{flavour}/{name}/ping",
                    model,
                    lambda m, _k, p=pong: p.put(m),
                )
            )

        def sink(_m, _k, name=name):
            counts[name] += 1

        keep.append(TypedSubscriber(session, f"bench/typed/{name}/sink", model, sink))
    keep.append(
        session.declare_queryable(
            "bench/count", lambda q: q.reply(q.key_expr, json.dumps(counts).encode())
        )
    )
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    session.close()


_BLOCK = zenoh.CongestionControl.BLOCK


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def count(session, key: str) -> int:
    for r in session.get("bench/count", timeout=2.0):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())[key]
    return -1


def wait_count(session, key: str, target: int, timeout: float = 60.0) -> float:
    end = time.perf_counter() + timeout
    while time.perf_counter() < end:
        if count(session, key) >= target:
            return time.perf_counter()
        time.sleep(0.002)
    raise TimeoutError(f"{key}: sink got fewer than {target}")


FLAVOURS = ("raw", "typed")


def latency(session, name: str, msg: s.Message, n: int) -> dict[str, list[float]]:
    """Round trips, interleaving raw and typed so drift hits both alike."""
    model = type(msg)
    wire = s.to_wire(msg)  # the same bytes the typed layer sends
    out: dict[str, list[float]] = {f: [] for f in FLAVOURS}
    got = threading.Event()
    pub = session.declare_publisher("bench/raw/ping", congestion_control=_BLOCK)
    keep = [session.declare_subscriber("bench/raw/pong", lambda _x: got.set())]
    send = {"raw": lambda: pub.put(wire.payload, attachment=wire.attachment)}
    for flavour in ("typed",):
        tpub = TypedPublisher(
            session, f"bench/{flavour}/{name}/ping", model, drop_when_congested=False
        )
        keep.append(tpub)
        keep.append(
            TypedSubscriber(
                session,
                f"bench/{flavour}/{name}/pong",
                model,
                lambda _m, _k: got.set(),
            )
        )
        send[flavour] = lambda p=tpub: p.put(msg)
    time.sleep(0.5)
    for i in range(2 * (n + 10)):
        flavour = FLAVOURS[i % 2]
        got.clear()
        t0 = time.perf_counter()
        send[flavour]()
        if not got.wait(5.0):
            raise TimeoutError("no pong")
        if i >= 20:
            out[flavour].append((time.perf_counter() - t0) * 1e6)
    pub.undeclare()
    for k in keep:
        (k.close if hasattr(k, "close") else k.undeclare)()
    return out


def throughput(session, name: str, msg: s.Message, n: int) -> dict[str, float]:
    model = type(msg)
    wire = s.to_wire(msg)
    pub = session.declare_publisher("bench/raw/sink", congestion_control=_BLOCK)
    tpub = TypedPublisher(session, f"bench/typed/{name}/sink", model, drop_when_congested=False)
    time.sleep(0.5)
    res = {}
    base = count(session, "raw")
    t0 = time.perf_counter()
    for _ in range(n):
        pub.put(wire.payload, attachment=wire.attachment)
    res["raw"] = n / (wait_count(session, "raw", base + n) - t0)
    base = count(session, name)
    t0 = time.perf_counter()
    for _ in range(n):
        tpub.put(msg)
    res["typed"] = n / (wait_count(session, name, base + n) - t0)
    pub.undeclare(), tpub.close()
    return res


def codec_table() -> list[tuple[str, int, float, float]]:
    rows = []
    msgs = all_messages() + [image_message()]
    for msg in msgs:
        model = type(msg)
        data = s.encode(msg)
        n = 200 if len(data) > 10000 else 5000
        enc = timeit.timeit(lambda m=msg: s.encode(m), number=n) / n * 1e6
        dec = timeit.timeit(lambda d=data, mo=model: s.decode(mo, d), number=n) / n * 1e6
        label = model.__name__ + (" (640x480 JPEG)" if len(data) > 10000 else "")
        rows.append((label, len(data), enc, dec))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="fewer iterations (smoke run)")
    args = ap.parse_args()
    if args.worker:
        worker(args.worker)
        return
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")
    w = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.bench_fabric", "--worker", endpoint],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert "ready" in w.stdout.readline()
    session = open_session(ZenohSettings(connect=[endpoint]))
    scale = 0.1 if args.quick else 1.0
    cases = [
        ("JointState", JOINTS, int(3000 * scale), int(20000 * scale)),
        ("CompressedImage", image_message(), int(600 * scale), int(1000 * scale)),
    ]
    from importlib.metadata import version

    print(
        f"# fabric benchmark: {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, eclipse-zenoh {version('eclipse-zenoh')}"
    )
    print(
        "\n| message | bytes | RTT p50 raw / typed (us) | ratio "
        "| RTT p99 raw / typed (us) | ratio "
        "| throughput raw / typed (msg/s) | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    try:
        for name, msg, n_lat, n_thr in cases:
            lat = latency(session, name, msg, n_lat)
            thr = throughput(session, name, msg, n_thr)
            p50 = {f: statistics.median(v) for f, v in lat.items()}
            p99 = {f: pct(v, 99) for f, v in lat.items()}
            size = len(s.to_wire(msg).payload)
            print(
                f"| {name} | {size} "
                f"| {p50['raw']:.0f} / {p50['typed']:.0f} | {p50['typed'] / p50['raw']:.2f}x "
                f"| {p99['raw']:.0f} / {p99['typed']:.0f} | {p99['typed'] / p99['raw']:.2f}x "
                f"| {thr['raw']:.0f} / {thr['typed']:.0f} | {thr['raw'] / thr['typed']:.2f}x |"
            )
        print("\n| codec | bytes | encode (us) | decode+validate (us) |")
        print("|---|---|---|---|")
        for label, size, enc, dec in codec_table():
            print(f"| {label} | {size} | {enc:.1f} | {dec:.1f} |")
    finally:
        session.close()
        w.stdin.close()
        w.wait(timeout=10)
        stop(router)


if __name__ == "__main__":
    main()
