"""Where the typed layer's round-trip time goes (issue 21): JointState ping-pong through a
router, four ways interleaved in one run, and the codec's cost when messages come apart.

    ./pnr py -m benchmarks.bench_typed_path [--n 3000]

raw: the typed layer's bytes, put and echoed as they are. si: the same with the Zenoh
encoding and source info the typed layer adds. codec: raw plus one validating decode
and one encode per hop (what the codec alone costs in the loop). typed: TypedPublisher
and TypedSubscriber at both ends. Then one decode timed in a tight loop and after a
sleep, which is how a 50 Hz stream meets it.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import threading
import time

import zenoh

import schemas as s
from services.fabric import TypedPublisher, TypedSubscriber, ZenohSettings, open_session
from tests.conftest import free_port, spawn, stop

JOINTS = s.JointState(position=[0.1] * 10, velocity=[0.2] * 10, effort=[0.3] * 10)
BLOCK = zenoh.CongestionControl.BLOCK
JSON = zenoh.Encoding("application/json")
WAYS = ("raw", "si", "codec", "typed")


def _tagged(pub) -> callable:
    """A put with the encoding and source info TypedPublisher adds."""
    pid, n = pub.id, [0]

    def put(payload) -> None:
        n[0] += 1
        pub.put(payload, encoding=JSON, source_info=zenoh.SourceInfo(pid, n[0]))

    return put


def worker(endpoint: str) -> None:
    z = open_session(ZenohSettings(connect=[endpoint]))
    pongs = {w: z.declare_publisher(f"bench/path/{w}/pong", congestion_control=BLOCK)
             for w in ("raw", "si", "codec")}  # fmt: skip
    tagged = _tagged(pongs["si"])
    echo = {
        "raw": lambda x: pongs["raw"].put(x.payload),
        "si": lambda x: tagged(x.payload),
        "codec": lambda x: pongs["codec"].put(
            s.encode(s.decode(s.JointState, x.payload.to_bytes()))
        ),
    }
    keep = [z.declare_subscriber(f"bench/path/{w}/ping", f) for w, f in echo.items()]
    typed = TypedPublisher(z, "bench/path/typed/pong", s.JointState, drop_when_congested=False)
    keep.append(TypedSubscriber(z, "bench/path/typed/ping", s.JointState,
                                lambda m, _k: typed.put(m)))  # fmt: skip
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes it
    z.close()


def round_trips(z, n: int) -> dict[str, list[float]]:
    got = threading.Event()
    wire = s.encode(JOINTS)
    pings = {w: z.declare_publisher(f"bench/path/{w}/ping", congestion_control=BLOCK)
             for w in ("raw", "si", "codec")}  # fmt: skip
    tagged = _tagged(pings["si"])
    send = {
        "raw": lambda: pings["raw"].put(wire),
        "si": lambda: tagged(wire),
        "codec": lambda: pings["codec"].put(s.encode(JOINTS)),
    }
    keep = [
        z.declare_subscriber("bench/path/raw/pong", lambda _x: got.set()),
        z.declare_subscriber("bench/path/si/pong", lambda x: (x.source_info, got.set())),
        z.declare_subscriber("bench/path/codec/pong",
                             lambda x: (s.decode(s.JointState, x.payload.to_bytes()), got.set())),
    ]  # fmt: skip
    typed = TypedPublisher(z, "bench/path/typed/ping", s.JointState, drop_when_congested=False)
    keep.append(TypedSubscriber(z, "bench/path/typed/pong", s.JointState,
                                lambda _m, _k: got.set()))  # fmt: skip
    send["typed"] = lambda: typed.put(JOINTS)
    time.sleep(1.0)
    out: dict[str, list[float]] = {w: [] for w in WAYS}
    for i in range(len(WAYS) * (n + 20)):
        way = WAYS[i % len(WAYS)]
        got.clear()
        t0 = time.perf_counter()
        send[way]()
        if not got.wait(5.0):
            raise TimeoutError(f"no pong ({way})")
        if i >= 20 * len(WAYS):
            out[way].append((time.perf_counter() - t0) * 1e6)
    return out


def decode_apart(gaps_s=(0.0, 0.0003, 0.001, 0.02), n: int = 2000) -> dict[float, float]:
    """Median decode time of one JointState, back to back and after each pause."""
    wire = s.encode(JOINTS)
    out = {}
    for gap in gaps_s:
        xs = []
        for _ in range(n if gap < 0.01 else n // 10):
            if gap:
                time.sleep(gap)
            t0 = time.perf_counter()
            s.decode(s.JointState, wire)
            xs.append((time.perf_counter() - t0) * 1e6)
        out[gap] = statistics.median(xs)
    return out


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=3000, help="round trips per way")
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")
    me = [sys.executable, "-m", "benchmarks.bench_typed_path"]
    w = subprocess.Popen([*me, "--worker", endpoint], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert "ready" in w.stdout.readline()
        z = open_session(ZenohSettings(connect=[endpoint]))
        rt = round_trips(z, args.n)
        z.close()
    finally:
        w.stdin.close()
        w.wait(10)
        stop(router)
    base50, base99 = statistics.median(rt["raw"]), pct(rt["raw"], 99)
    print("| way | RTT p50 (us) | x raw | RTT p99 (us) | x raw |")
    print("|---|---|---|---|---|")
    for way in WAYS:
        p50, p99 = statistics.median(rt[way]), pct(rt[way], 99)
        print(f"| {way} | {p50:.0f} | {p50 / base50:.2f}x | {p99:.0f} | {p99 / base99:.2f}x |")
    print("\n| JointState decode | median (us) |\n|---|---|")
    for gap, us in decode_apart().items():
        print(f"| {'back to back' if not gap else f'after {gap * 1e3:g} ms asleep'} | {us:.1f} |")


if __name__ == "__main__":
    main()
