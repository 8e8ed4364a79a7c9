"""Where a training sample's CPU goes in lerobot's LeRobotDataset, for the small preset.

    ./pnr py -m benchmarks.bench_loader DATASET [--samples 200] [--chunk 50]

Why: half of a CPU training step was once data loading, and issue 17 lists a decoded-frame
cache or a faster data path as a lever. This measures, on one core, what one sample of
a batch costs as lerobot-train gets it (`dataset[i]` with the action chunk's delta
timestamps), then the same with the video decode timed apart and with it skipped, so the
lever's size is known before anyone builds it: the action chunk's query (50 rows through
Hugging Face datasets), the two cameras' frames (torchcodec), and the rest.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("dataset", type=Path, help="a converted dataset (recorder convert --out)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--chunk", type=int, default=50, help="action chunk (the small preset: 50)")
    args = ap.parse_args()
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    torch.set_num_threads(1)
    fps = LeRobotDatasetMetadata("local/pnr", root=args.dataset).fps
    deltas = {"action": [i / fps for i in range(args.chunk)]}
    ds = LeRobotDataset("local/pnr", root=args.dataset, delta_timestamps=deltas)
    idx = [int(i) for i in np.random.default_rng(0).integers(0, len(ds), args.samples)]
    ds[0]  # opens the files
    reader = ds._ensure_reader()
    spent: dict[str, list[float]] = {"video": [], "chunk": []}

    def timed(name, fn):
        def run(*a):
            t = time.perf_counter()
            out = fn(*a)
            spent[name].append(time.perf_counter() - t)
            return out

        return run

    videos, chunk = reader._query_videos, reader._query_hf_dataset
    t = time.perf_counter()
    for i in idx:
        ds[i]
    whole = (time.perf_counter() - t) / len(idx)
    reader._query_videos, reader._query_hf_dataset = timed("video", videos), timed("chunk", chunk)
    for i in idx:
        ds[i]
    reader._query_videos = lambda *_a: {}
    t = time.perf_counter()
    for i in idx:
        ds[i]
    no_video = (time.perf_counter() - t) / len(idx)
    reader._query_videos, reader._query_hf_dataset = videos, chunk
    v, c = np.mean(spent["video"]), np.mean(spent["chunk"])
    cpu = platform.processor() or platform.machine()
    cams = len(ds.meta.video_keys)
    print(f"# {cpu}, {args.dataset}: {len(ds)} frames, {cams} cameras, chunk {args.chunk}, "
          f"{len(idx)} samples, 1 thread")  # fmt: skip
    print("| part | ms per sample | share |\n|---|---|---|")
    for name, ms in [
        ("whole sample (`dataset[i]`)", whole),
        ("action chunk query (HF datasets)", c),
        ("video frames (torchcodec)", v),
        ("rest (row, padding, task)", max(whole - c - v, 0.0)),
        ("whole sample, video skipped", no_video),
    ]:
        print(f"| {name} | {ms * 1e3:.1f} | {ms / whole:.0%} |")


if __name__ == "__main__":
    main()
