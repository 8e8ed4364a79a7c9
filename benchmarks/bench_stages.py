"""Stage detectors vs the sim judge over recorded episodes: moment error per stage.

    ./pnr py -m benchmarks.bench_stages data/episodes_trained/*.mcap

For every episode (with cameras, as the converter reads them): the detectors' moment
of each stage minus the judge's, the decision delay (when the detector could say so,
after the moment), and stages one side saw and the other did not.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from recorder.align import EpisodeError, align, load_episode
from recorder.labels import label_episode, observations
from services.stages import StageTracker


def main(paths: list[Path]) -> None:
    err: dict[str, list[float]] = {"pick": [], "press": [], "place": []}
    delay: dict[str, list[float]] = {k: [] for k in err}
    mismatch = []
    for path in paths:
        try:
            ep = load_episode(path)
            al = align(ep)
        except EpisodeError as e:
            print(f"skip {path.name}: {e}")
            continue
        obs = observations(ep, al)
        lab = label_episode(ep, al, obs)
        tracker = StageTracker()
        for o in obs:
            for ev in tracker.update(o):
                if ev.kind == "confirmed":
                    delay[ev.stage.value].append(ev.t - ev.at)
        for st in err:
            d, t = lab.detected_times.get(st), lab.truth_times.get(st)
            if d is not None and t is not None:
                err[st].append(d - t)
            elif (d is None) != (t is None):
                mismatch.append(f"{path.name}: {st} detected {d} truth {t}")
    print(f"{len(paths)} episodes")
    for st, e in err.items():
        a, dl = np.array(e) * 1e3, np.array(delay[st]) * 1e3
        if not len(a):
            continue
        within = np.mean(np.abs(a) <= 200.0 + 1e-6) * 100
        print(
            f"{st:6s} n={len(a)} error mean {a.mean():+.0f} ms, median {np.median(a):+.0f}, "
            f"min {a.min():+.0f}, max {a.max():+.0f}; within 200 ms: {within:.0f}%; "
            f"decided after the moment: median {np.median(dl):.0f} ms, max {dl.max():.0f} ms"
        )
    print(f"stages seen by one side only: {len(mismatch)}")
    for m in mismatch:
        print("  " + m)


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        raise SystemExit(0)
    main([Path(p) for p in sys.argv[1:]])
