"""F/T analysis plot of an episode, as in the paper's figure.

Wrist force x and torques y, z over time (or every axis), with the stage phases
from the supervisor's detectors as shaded bands and sim truth's stage times as
dashed lines where the file has them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recorder.align import align, load_episode
from recorder.labels import label_episode

AXES = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")
PAPER_AXES = ("force_x", "torque_y", "torque_z")
BANDS = {0: ("Pick", "#cfe3f7"), 1: ("Press", "#f9d9b8"), 2: ("Place", "#d3efc9")}


def plot_episode(path: Path, out: Path, all_axes: bool = False) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = load_episode(path)
    al = align(ep)
    labels = label_episode(ep, al)
    t0 = int(al.ticks[0])
    t = (ep.wrench.stamps - t0) / 1e9
    inside = (t >= 0) & (t <= (int(al.ticks[-1]) - t0) / 1e9)
    wrench = np.array([w.force + w.torque for w in ep.wrench.values])[inside]
    t = t[inside]
    names = AXES if all_axes else PAPER_AXES
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 1.8 * len(names) + 0.8), sharex=True)
    t_frames = (al.ticks - t0) / 1e9
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        ax.plot(t, wrench[:, AXES.index(name)], lw=0.8, color="#1f3b73")
        ax.set_ylabel(f"{name.replace('_', ' ')}\n[{'N' if name.startswith('force') else 'N m'}]")
        ax.grid(alpha=0.3)
        for label, (text, color) in BANDS.items():
            on = labels.detected == label
            if not on.any():
                continue
            a, b = t_frames[np.argmax(on)], t_frames[len(on) - 1 - np.argmax(on[::-1])]
            ax.axvspan(a, b, color=color, alpha=0.8, lw=0, label=text)
        for ts in (labels.truth_times or {}).values():
            if ts is not None:
                ax.axvline(ts, color="k", ls="--", lw=0.8)
    first = np.atleast_1d(axes)[0]
    first.legend(loc="upper right", ncol=3, fontsize=8, framealpha=0.9)
    kinds = ep.metadata.get("bottle_kinds", "")
    title = f"{path.name}  outcome={ep.metadata.get('outcome', '?')}"
    if labels.truth_times:
        title += "  (dashed: sim-truth stage times)"
    first.set_title(title + (f"\n{kinds}" if kinds else ""), fontsize=9)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
