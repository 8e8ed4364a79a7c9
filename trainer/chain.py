"""The training chain's loss curve: every link's loss on one axis of total steps.

Each session on a new machine trains one link from the shipped model (`trainer train
--init-from`), and only models/ outlives the machine. So the export writes the chain so
far into the shipped folder (chain_loss.csv: the parent's chain, then this run's rows
moved on by the parent's total steps), and the next link's export goes on from it. A
session that finds the last one's disk resumes its run instead, and its export ships the
same link again, longer, over the link's own earlier export.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from trainer.train import chain_steps, read_loss_csv

CHAIN_CSV = "chain_loss.csv"
CHAIN_PNG = "chain_loss.png"
Row = tuple[int, float, int]  # total step, loss, link


def read_loss(folder: Path) -> list[tuple[int, float]]:
    """A run's own loss.csv rows (step, loss); [] if it has none."""
    return [(step, loss) for step, loss, _ in read_loss_csv(folder)]


def read_chain(folder: Path) -> list[Row]:
    path = folder / CHAIN_CSV
    if not path.is_file():
        return []
    with open(path) as f:
        return [(int(r["step"]), float(r["loss"]), int(r["link"])) for r in csv.DictReader(f)]


def parent_chain(parent: dict) -> list[Row]:
    """The chain up to a run's parent, from the parent's folder if it still holds that
    parent (its steps add up to the ones the run inherited); [] when it is gone."""
    folder = Path(parent["checkpoint"])
    try:
        rec = json.loads((folder / "pnr_train.json").read_text())
    except (OSError, ValueError):
        return []
    inherited = rec.get("init_from") or {}
    before = int(inherited.get("step", 0))
    rows = read_chain(folder)
    if chain_steps(rec) != int(parent["step"]):
        # replaced since: by an earlier export of a run with the same parent (this run
        # resumed on the same disk and exported again), whose earlier links are the
        # parent's chain; or by another model, whose rows say nothing of this parent
        same_parent = before == int(parent["step"]) and inherited.get("train_s") == parent.get(
            "train_s"
        )
        return [r for r in rows if r[2] < rows[-1][2]] if same_parent and rows else []
    if rows:
        return rows
    if before:
        return []  # a later link exported without its chain: its parents' rows are unknown
    return [(s, loss, 1) for s, loss in read_loss(folder) if s <= int(rec.get("step") or 0)]


def chain_rows(run: Path, record: dict) -> list[Row]:
    """The whole chain up to `record`'s checkpoint: the parent's rows, then the run's own
    (those up to the checkpoint's step) at the parent's total step plus their own."""
    parent = record.get("init_from")
    rows, offset, link = [], 0, 1
    if parent:
        rows = parent_chain(parent)
        offset = int(parent["step"])
        link = rows[-1][2] + 1 if rows else 2
    step = int(record.get("step") or 0)
    rows += [(offset + s, loss, link) for s, loss in read_loss(run) if s <= step]
    return rows


def write_chain(rows: list[Row], folder: Path) -> None:
    with open(folder / CHAIN_CSV, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss", "link"])
        w.writerows(rows)


def plot_chain(folders: list[Path], out: Path) -> Path:
    """Each shipped model's chain on one log axis, a dotted line where each link began."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    starts: dict[int, int] = {}
    for folder in folders:
        rows = read_chain(folder)
        if not rows:
            continue
        try:
            variant = json.loads((folder / "pnr_train.json").read_text())["variant"].upper()
        except (OSError, ValueError, KeyError):
            variant = folder.name
        ax.plot([r[0] for r in rows], [r[1] for r in rows], lw=1.2, label=variant)
        for prev, row in zip(rows, rows[1:], strict=False):
            if row[2] != prev[2]:  # a link began where its parent ended
                starts.setdefault(row[2], prev[0])
    for link, s in sorted(starts.items()):
        ax.axvline(s, ls=":", lw=0.9, color="#888888")
        ax.text(s, 1.0, f" link {link}", transform=ax.get_xaxis_transform(), va="top",
                fontsize=7, color="#555555")  # fmt: skip
    ax.set_xlabel("step (total over the chain's links)")
    ax.set_ylabel("training loss (L1 + KL)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
