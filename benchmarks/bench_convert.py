"""Converter speed on a 2-minute episode at the paper's rates, vs raw lerobot add_frame.

    ./pnr py -m benchmarks.bench_convert [--episode FILE] [--seconds 120]

A recorded scripted episode (collected here when none is given, lockstep, both
cameras) is tiled in time to --seconds and written as one MCAP. Then, per image
size: `recorder convert` end to end (read MCAP, decode JPEGs, align, detect stages,
encode videos), and lerobot's own LeRobotDataset.create/add_frame/save_episode/
finalize on the same frames already decoded and aligned (the raw library doing the
same dataset work), with the same encoder settings, in the same process.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import schemas as s
from recorder.align import CAMERAS, align, load_episode
from recorder.convert import ConvertOptions, _preset, _quiet_libraries, convert
from recorder.dataset_format import FPS, features
from recorder.mcap_io import EpisodeWriter, read_messages
from schemas import CONTROL_PERIOD_S, keys
from services.observation import decode_image

TICK_NS = round(CONTROL_PERIOD_S * 1e9)


def tile(src: Path, dst: Path, seconds: float) -> float:
    """Repeat an episode back to back (stamps and ticks shifted) to `seconds` long."""
    recs = list(read_messages(src))
    models = {r.key: keys.topic_for_key(r.key, "ghost-01") for r in recs}
    msgs = []
    for r in recs:
        topic = models[r.key]
        if topic is None or topic.model in (s.RobotStatus, s.TeleopSession):
            continue
        msgs.append((r.key, topic.model, s.decode(topic.model, r.data)))
    stamps = [m.stamp_ns for _, _, m in msgs]
    span = (max(stamps) - min(stamps)) // TICK_NS * TICK_NS + TICK_NS
    w = EpisodeWriter(dst)
    w.metadata("episode_start", {"robot_id": "ghost-01", "operator": "scripted", "task": "bench"})
    out_ns = 0
    rep = 0
    while out_ns < seconds * 1e9:
        shift = rep * span
        for key, model, m in msgs:
            if isinstance(m, s.CompressedImage):
                new = m.model_copy(update={"timestamp": s.Time.from_ns(m.stamp_ns + shift)})
            else:
                upd = {"stamp_ns": m.stamp_ns + shift}
                if getattr(m, "tick", None) is not None:
                    upd["tick"] = m.tick + shift // TICK_NS
                new = m.model_copy(update=upd)
            if new.stamp_ns - min(stamps) >= seconds * 1e9:
                continue
            w.add(key, model, s.encode(new), new.stamp_ns, new.stamp_ns)
        rep += 1
        out_ns = rep * span
    w.finish()
    return min(seconds, out_ns / 1e9)


def raw_lerobot(
    src: Path, size: tuple[int, int], opts: ConvertOptions, root: Path
) -> tuple[float, int]:
    """lerobot alone: frames decoded and aligned beforehand, then timed dataset writing."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ep = load_episode(src)
    al = align(ep)
    images = {
        c: {i: decode_image(ep.images[c].values[i].data, size) for i in set(al.images[c].tolist())}
        for c in CAMERAS
    }
    frames = []
    for k in range(len(al)):
        js = ep.joints.values[al.joints[k]]
        w = ep.wrench.values[al.wrench[k]]
        frames.append(
            {
                "observation.state": np.asarray(js.position + w.force + w.torque, np.float32),
                "action": np.asarray(ep.commands.values[al.action[k]].position, np.float32),
                "stage": np.zeros(1, np.int64),
                "stage_truth": np.zeros(1, np.int64),
                "task": ep.task,
                **{f"observation.images.{c}": images[c][int(al.images[c][k])] for c in CAMERAS},
            }
        )
    enc = RGBEncoderConfig(
        vcodec=opts.vcodec, crf=opts.crf, g=opts.gop, preset=_preset(opts.vcodec)
    )
    t = time.perf_counter()
    ds = LeRobotDataset.create(
        "local/raw",
        FPS,
        features("ftact", size),
        root=root,
        use_videos=True,
        rgb_encoder=enc,
        streaming_encoding=True,
        encoder_threads=1,
        encoder_queue_maxsize=100_000,  # never drop: raw gets unlimited buffering
    )
    for f in frames:
        ds.add_frame(dict(f))
    ds.save_episode()
    ds.finalize()
    return time.perf_counter() - t, len(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episode", type=Path, help="a recorded episode (default: collect one)")
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--sizes", default="480x640,96x128")
    ap.add_argument("--codecs", default="h264,libsvtav1", help="first one also runs `convert`")
    args = ap.parse_args()
    _quiet_libraries()
    work = Path(tempfile.mkdtemp(prefix="bench_convert_"))
    try:
        src = args.episode
        if src is None:
            from recorder.collect import collect

            collect(1, "trained", work / "ep", 3, "lockstep", True, None)
            src = next((work / "ep").glob("*.mcap"))
        long = work / "long.mcap"
        seconds = tile(src, long, args.seconds)
        print(
            f"machine: {platform.node()} {platform.machine()}, {_cpus()} CPUs; "
            f"episode {seconds:.0f} s tiled from {src.name} ({long.stat().st_size / 1e6:.0f} MB)"
        )
        print("| image size | codec | step | wall (s) | real-time factor | vs raw lerobot |")
        print("|---|---|---|---|---|---|")
        codecs = args.codecs.split(",")
        for size_text in args.sizes.split(","):
            size = tuple(int(v) for v in size_text.split("x"))
            for i, codec in enumerate(codecs):
                opts = ConvertOptions(
                    out=work / "conv", image_size=size, vcodec=codec, progress=False
                )
                raw_s, n = raw_lerobot(long, size, opts, work / "raw")
                shutil.rmtree(work / "raw")
                print(
                    f"| {size_text} | {codec} | raw lerobot add_frame+save_episode | {raw_s:.1f} "
                    f"| {n / FPS / raw_s:.2f}x | 1.00 |",
                    flush=True,
                )
                if i > 0:
                    continue
                t = time.perf_counter()
                report = convert([long], opts)
                conv_s = time.perf_counter() - t
                assert report.converted, report.results
                shutil.rmtree(work / "conv")
                print(
                    f"| {size_text} | {codec} | recorder convert (MCAP to dataset) | {conv_s:.1f} "
                    f"| {n / FPS / conv_s:.2f}x | {conv_s / raw_s:.2f} |",
                    flush=True,
                )
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    main()
