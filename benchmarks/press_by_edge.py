"""Press success by where the table's edge was, from stored evaluations.

    ./pnr py -m benchmarks.press_by_edge docs/evals/ftact-short8700avg_trained_s1000000_n100.json \\
        docs/evals/short/ftact-short8700avg_trained_s1000000_n100_rerun.json \\
        docs/evals/nearly/ftact-nearly9700avg_trained_s1000000_n100.json \\
        docs/evals/act-short8700avg_trained_s1000000_n100.json --png docs/press_by_edge.png

Each trial's scene variation is drawn again from its seed (sim_robot/variation.py: the
policies never see it); of the trials that picked, it counts the presses the judge saw
per band of the front edge's offset, and tests whether failed presses had the edge
further out (Mann-Whitney). Why: the failed presses of both policies stop a few
degrees short (docs/RESULTS.md), and this is where they are.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_robot.variation import draw

BANDS_MM = (-10.0, -5.0, 0.0, 5.0, 10.0)  # the trained split's edge range in four bands
BANDS = list(zip(BANDS_MM[:-1], BANDS_MM[1:], strict=True))


@dataclass
class EdgeRow:
    name: str
    pressed: list[int]  # per band
    picked: list[int]
    failed_mean_mm: float
    pressed_mean_mm: float
    p_value: float


def edge_row(path: Path) -> EdgeRow:
    from scipy.stats import mannwhitneyu

    doc = json.loads(path.read_text())
    split = doc.get("split", "trained")
    picked = [t for t in doc["trials"] if t["stages"]["pick"] is not None]
    dx = np.array([1000.0 * draw(t["seed"], split).table_dx for t in picked])
    ok = np.array([t["stages"]["press"] is not None for t in picked])
    band = np.clip(np.searchsorted(BANDS_MM, dx, side="right") - 1, 0, len(BANDS) - 1)
    pressed = [int(ok[band == b].sum()) for b in range(len(BANDS))]
    counts = [int((band == b).sum()) for b in range(len(BANDS))]
    both = ok.any() and (~ok).any()
    p = float(mannwhitneyu(dx[ok], dx[~ok]).pvalue) if both else float("nan")
    return EdgeRow(path.name.removesuffix(".json"), pressed, counts,
                   float(dx[~ok].mean()) if (~ok).any() else float("nan"),
                   float(dx[ok].mean()) if ok.any() else float("nan"), p)  # fmt: skip


def plot(rows: list[EdgeRow], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centres = [(a + b) / 2 for a, b in BANDS]
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 4.5 / max(1, len(rows))
    for i, r in enumerate(rows):
        rate = [100.0 * p / n if n else np.nan for p, n in zip(r.pressed, r.picked, strict=True)]
        x = [c - 2.25 + width * (i + 0.5) for c in centres]
        ax.bar(x, rate, width, label=r.name)
    ax.set_xticks(centres, [f"{a:+.0f} to {b:+.0f}" for a, b in BANDS])
    ax.set_xlabel("table front edge offset, mm (+: further from the robot)")
    ax.set_ylabel("presses the judge saw, % of picks")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    ax.set_title("Press success by where the table edge was (trained scenes)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+", type=Path, help="trainer eval JSON files")
    ap.add_argument("--png", type=Path, help="write a bar chart here")
    args = ap.parse_args(argv)
    rows = [edge_row(p) for p in args.evals]
    for r in rows:
        bands = " | ".join(f"{p}/{n}" for p, n in zip(r.pressed, r.picked, strict=True))
        print(f"{r.name}: {bands}  failed {r.failed_mean_mm:+.1f} mm, pressed "
              f"{r.pressed_mean_mm:+.1f} mm, Mann-Whitney p = {r.p_value:.3g}")  # fmt: skip
    if args.png:
        plot(rows, args.png)
        print(f"plot: {args.png}")


if __name__ == "__main__":
    main()
