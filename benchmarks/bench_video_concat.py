"""What lerobot's per-episode video append costs as a dataset's video file grows.

lerobot's writer appends each saved episode to the camera's current video file by
remuxing the whole file (`concatenate_video_files`, stream copy) until the file reaches
`video_files_size_in_mb` (200 MB). So an episode's save costs in proportion to the
episodes already in that file, and a conversion that never finalizes pays that for every
file's full 200 MB. `recorder convert` finalizes every `--checkpoint-every` episodes,
which also starts new, small files. This times one append onto files of growing size.

    ./pnr py -m benchmarks.bench_video_concat DS/videos/CAMERA/chunk-000/file-000.mp4

(DS: a dataset of one converted episode.)
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("video", type=Path, help="one episode's mp4 (a dataset's first file of one)")
    ap.add_argument("--doublings", default="0,4,6,7", help="sizes: the episode doubled k times")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    from lerobot.datasets.video_utils import concatenate_video_files

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        piece, base, work = d / "piece.mp4", d / "base.mp4", d / "work.mp4"
        shutil.copy(args.video, piece)
        shutil.copy(piece, base)
        made = 0
        print("| file before the append (MB) | episodes in it | append one episode (s) |")
        print("|---|---|---|")
        for k in sorted(map(int, args.doublings.split(","))):
            for _ in range(k - made):
                shutil.copy(base, work)
                concatenate_video_files([base, work], base)
            made = k
            times = []
            for _ in range(args.repeats):
                shutil.copy(base, work)
                t0 = time.perf_counter()
                concatenate_video_files([work, piece], work)
                times.append(time.perf_counter() - t0)
            mb = base.stat().st_size / 2**20
            print(f"| {mb:.0f} | {2**k} | {', '.join(f'{t:.2f}' for t in times)} |")


if __name__ == "__main__":
    main()
