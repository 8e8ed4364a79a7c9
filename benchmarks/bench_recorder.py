"""Recorder at full sensor rates: drops, CPU share, write throughput vs raw mcap Writer.

    ./pnr py -m benchmarks.bench_recorder [--seconds 600]

A realtime sim robot with every camera and the recorder run as real processes
behind a router; afterwards the recorded messages are written again, in this
process, by the recorder's own path and by a bare mcap.writer.Writer.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

import schemas as s
from recorder.inspect_file import inspect
from recorder.mcap_io import EpisodeWriter, read_messages
from schemas import keys
from tests.conftest import free_port, spawn, stop

RID = "ghost-01"


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rewrite(records, ours: bool) -> float:
    """Seconds to write these messages to an in-memory MCAP."""
    buf = io.BytesIO()
    models = {r.key: keys.topic_for_key(r.key, RID).model for r in records}
    t = time.perf_counter()
    if ours:
        w = EpisodeWriter(buf, chunk_size=256 * 1024)
        for r in records:
            w.add(r.key, models[r.key], r.data, r.log_ns, r.pub_ns)
        w.writer.finish()  # finish() would also close the in-memory buffer
    else:
        w = Writer(buf, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="", library="bench")
        chans = {}
        for r in records:
            if r.key not in chans:
                sid = w.register_schema(r.schema_name, "jsonschema", b"{}")
                chans[r.key] = w.register_channel(r.key, "json", sid)
            w.add_message(chans[r.key], r.log_ns, r.data, r.pub_ns)
        w.finish()
    return time.perf_counter() - t


def full_path(records) -> float:
    """Seconds for the live path: validate each wire message, re-encode images, write."""
    wire = []
    for r in records:
        model = keys.topic_for_key(r.key, RID).model
        if model is s.CompressedImage:
            w = s.to_wire(s.decode(model, r.data))
            wire.append((r, model, w.payload, w.attachment))
        else:
            wire.append((r, model, r.data, None))
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    chans = {}
    t = time.perf_counter()
    for r, model, payload, att in wire:
        msg = s.from_wire(model, payload, att)
        data = payload if model is not s.CompressedImage else s.encode(msg)
        if r.key not in chans:
            chans[r.key] = w.register_channel(
                r.key, "json", w.register_schema(s.schema_name(model), "jsonschema", b"{}")
            )
        w.add_message(chans[r.key], r.log_ns, data, msg.stamp_ns)
    w.finish()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/pnr-bench-recorder"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for f in args.out.glob("*.mcap"):
        f.unlink()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "deploy", "router", "--listen", endpoint, ready="ready")
    sim = spawn(
        "-m", "sim_robot", "--connect", endpoint, "--scenario", "0", ready="ready", timeout=90
    )
    try:
        time.sleep(3)
        rec = spawn(
            "-m",
            "recorder",
            "record",
            "--connect",
            endpoint,
            "--out",
            str(args.out),
            "--duration",
            str(args.seconds),
            ready="ready",
            timeout=60,
        )
        c0, t0 = cpu_seconds(rec.pid), time.monotonic()
        time.sleep(args.seconds - 1)
        c1, t1 = cpu_seconds(rec.pid), time.monotonic()
        rec.wait(timeout=120)
    finally:
        stop(sim)
        stop(router)
    (path,) = args.out.glob("*.mcap")
    channels, meta = inspect(path)
    records = list(read_messages(path))
    total_bytes = sum(len(r.data) for r in records)
    runs = [(rewrite(records, False), rewrite(records, True)) for _ in range(2)]  # interleaved
    t_raw, t_ours = min(r[0] for r in runs), min(r[1] for r in runs)
    t_full = full_path(records)
    print(
        f"# recorder benchmark: {platform.machine()}, {os.cpu_count()} cores, "
        f"{args.seconds:.0f} s realtime episode, all cameras"
    )
    print(
        f"\nrecorder CPU: {100 * (c1 - c0) / (t1 - t0):.1f}% of one core; "
        f"dropped {meta['episode']['recorder_dropped']}, "
        f"rejected {meta['episode']['recorder_rejected']}, file {path.stat().st_size / 1e6:.0f} MB"
        f" for {total_bytes / 1e6:.0f} MB of messages"
    )
    print("\n| key | messages | rate (Hz) | drops (seq gaps) |\n|---|---|---|---|")
    for ch in sorted(channels.values(), key=lambda c: c.key):
        print(f"| {ch.key} | {ch.count} | {ch.rate_hz:.2f} | {ch.drops} |")
    n = len(records)
    print(f"\nwrite throughput, {n} messages, {total_bytes / 1e6:.0f} MB (zstd, 256 KiB chunks):")
    print(f"- raw mcap Writer: {n / t_raw:.0f} msg/s, {total_bytes / t_raw / 1e6:.0f} MB/s")
    print(f"- recorder's EpisodeWriter: {n / t_ours:.0f} msg/s, ratio {t_raw / t_ours:.2f}x of raw")
    print(
        f"- recorder's full path (validate, image JSON re-encode, write): {n / t_full:.0f} msg/s,"
        f" ratio {t_raw / t_full:.2f}x of raw"
    )


if __name__ == "__main__":
    main()
