"""Which scenarios a checkpoint was trained on, and the check that an evaluation avoids
them.

A trial on a scene the policy was trained on measures memory, not the policy. The
training record (pnr_train.json) keeps the (split, seed) of every episode in the
dataset it trained on; a fine-tune keeps its parent's as well. `trainer eval` refuses
seeds that are in it unless told it is on purpose.
"""

from __future__ import annotations

import json
from pathlib import Path

from recorder.dataset_format import EPISODES_FILE


def dataset_scenarios(root: Path) -> dict[str, list[int]]:
    """{split: sorted seeds} of the episodes in a dataset written by `recorder convert`."""
    out: dict[str, set[int]] = {}
    path = Path(root) / EPISODES_FILE
    if path.is_file():
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            rec = json.loads(line)
            split, seed = rec.get("scenario_split"), rec.get("scenario_seed")
            if split is not None and seed is not None:
                out.setdefault(split, set()).add(int(seed))
    return {split: sorted(seeds) for split, seeds in out.items()}


def merge(*scenarios: dict[str, list[int]]) -> dict[str, list[int]]:
    out: dict[str, set[int]] = {}
    for sc in scenarios:
        for split, seeds in (sc or {}).items():
            out.setdefault(split, set()).update(seeds)
    return {split: sorted(seeds) for split, seeds in out.items()}


def training_overlap(record: dict, split: str, seeds: range) -> list[int] | None:
    """Evaluation seeds of `split` that the checkpoint was trained on; None when its
    record does not say (a checkpoint trained elsewhere, or before records kept it)."""
    known = record.get("scenarios")
    if known is None:
        return None
    trained = set(known.get(split, []))
    return [s for s in seeds if s in trained]
