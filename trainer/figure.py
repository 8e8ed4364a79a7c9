"""Table I as a chart: cumulative success per stage with Wilson 95% intervals, one bar
per evaluation, so the overlap of the intervals can be seen at a glance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trainer.report import STAGES, policy_name

COLOURS = {"FTACT": "#1f3b73", "ACT": "#d9822b"}
# The paper's Table I (../shared/reference/ftact-paper.tex; 5 real trials per cell), drawn
# as markers for reference: Pick, Press, Place, Total.
PAPER = {
    ("FTACT", "trained"): (100, 100, 100, 100),
    ("FTACT", "untrained"): (100, 100, 80, 80),
    ("ACT", "trained"): (100, 80, 80, 80),
    ("ACT", "untrained"): (100, 80, 60, 60),
}


def plot_table(evals: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = [*STAGES, "total"]
    splits = sorted({ev["split"] for ev in evals}, key=["trained", "untrained"].index)
    fig, axes = plt.subplots(1, len(splits), figsize=(5.2 * len(splits), 3.9), sharey=True)
    for ax, split in zip(np.atleast_1d(axes), splits, strict=True):
        group = [ev for ev in evals if ev["split"] == split]
        width = 0.8 / len(group)
        for i, ev in enumerate(group):
            s = ev["summary"]
            stats = [s["stages"][st] for st in STAGES] + [s["total"]]
            rate = np.array([100 * st["rate"] for st in stats])
            lo = rate - [100 * st["ci95"][0] for st in stats]
            hi = [100 * st["ci95"][1] for st in stats] - rate
            name = policy_name(ev)
            variant = name.split(" ")[0]
            x = np.arange(len(columns)) + (i - (len(group) - 1) / 2) * width
            ax.bar(x, rate, width, yerr=[lo, hi], capsize=3, label=f"{name}, n={s['trials']}",
                   color=COLOURS.get(variant, "#777777"), alpha=0.9)  # fmt: skip
            paper = PAPER.get((variant, split))
            if paper:
                ax.plot(x, paper, "_", ms=14, mew=2.5, color=COLOURS[variant],
                        label="paper (5 real trials)" if i == 0 else None)  # fmt: skip
        ax.set_xticks(np.arange(len(columns)), [c.capitalize() for c in columns])
        ax.set_title(f"{split} bottles")
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    first = np.atleast_1d(axes)[0]
    first.set_ylabel("success [%] (cumulative)")
    fig.legend(*first.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
