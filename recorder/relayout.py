"""An ftact dataset -> the act or ftact_env layout of the same recordings, without decoding.

The layouts differ only in where the wrench sits (recorder.dataset_format.features):
act drops the six wrench values from observation.state, ftact_env moves them to
observation.environment_state. The videos, actions, stages and episode records are
the same, and lerobot's statistics are per dimension, so slicing them gives what a
conversion from the MCAPs would give. Converting the campaign's 400 episodes again
would cost about 70 min of this machine (10.5 s an episode, docs/BENCHMARKS.md); this
takes seconds (videos are hard-linked where the file system allows).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from recorder.dataset_format import DATASET_FILE, EPISODES_FILE, features
from schemas import JOINT_NAMES

STATE, ENV = "observation.state", "observation.environment_state"
TARGETS = ("act", "ftact_env")
N = len(JOINT_NAMES)  # joints come first in an ftact state, the wrench after them


def _split(values, target: str) -> dict[str, object]:
    """One ftact state value (a frame, or a per-dimension statistic) in the target layout."""
    v = np.asarray(values)
    if v.ndim == 0 or v.shape[-1] != N + 6:  # count, and other per-feature scalars
        return {STATE: values} | ({ENV: values} if target == "ftact_env" else {})
    out = {STATE: v[..., :N]}
    if target == "ftact_env":
        out[ENV] = v[..., N:]
    return out


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed
        shutil.copy2(src, dst)


def relayout(src: Path, out: Path, target: str) -> Path:
    """Write `src` (layout ftact) to `out` in `target`; returns `out`."""
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode

    if target not in TARGETS:
        raise ValueError(f"target layout must be one of {', '.join(TARGETS)}, not {target!r}")
    meta_file = src / DATASET_FILE
    if not meta_file.is_file():
        raise ValueError(f"{src} is not a dataset written by `recorder convert`")
    meta = json.loads(meta_file.read_text())
    if meta.get("layout") != "ftact":
        raise ValueError(f"{src} holds layout {meta.get('layout')!r}; relayout reads ftact")
    if out.exists():
        raise ValueError(f"{out} exists; relayout writes a new dataset")
    info = json.loads((src / "meta/info.json").read_text())
    want = features(target, tuple(meta["image_size"]))
    feats = {}  # the new state features where the old one was, in lerobot's info form
    for key, value in info["features"].items():
        if key != STATE:
            feats[key] = value
            continue
        for k in (STATE, ENV):
            if k in want:
                feats[k] = {**want[k], "shape": list(want[k]["shape"])}
    info["features"] = feats

    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    for f in sorted(p for p in src.rglob("*") if p.is_file()):
        rel = f.relative_to(src)
        if rel.parts[0] == "videos" or str(rel) in (EPISODES_FILE, "meta/tasks.parquet"):
            _link_or_copy(f, tmp / rel)

    schema = get_hf_features_from_features(
        {k: {**v, "shape": tuple(v["shape"])} for k, v in info["features"].items()}
    ).arrow_schema
    for f in sorted((src / "data").rglob("*.parquet")):
        table = pq.read_table(f)
        flat = table.column(STATE).combine_chunks().flatten().to_numpy()
        columns = {k: table.column(k) for k in table.column_names if k != STATE}
        for key, part in _split(flat.reshape(-1, N + 6), target).items():
            columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(part.ravel()), part.shape[1])
        table = pa.table([columns[k] for k in schema.names], schema=schema)
        dst = tmp / f.relative_to(src)
        dst.parent.mkdir(parents=True, exist_ok=True)
        write_table_one_row_group_per_episode(table, dst)

    prefix = f"stats/{STATE}/"
    for f in sorted((src / "meta/episodes").rglob("*.parquet")):
        df = pd.read_parquet(f)
        for col in [c for c in df.columns if c.startswith(prefix)]:
            parts = [_split(v, target) for v in df.pop(col)]
            for key in parts[0]:
                df[f"stats/{key}/{col[len(prefix) :]}"] = [p[key] for p in parts]
        dst = tmp / f.relative_to(src)
        dst.parent.mkdir(parents=True, exist_ok=True)
        df.to_parquet(dst)

    stats = json.loads((src / "meta/stats.json").read_text())
    state = stats.pop(STATE)
    for stat, value in state.items():
        for key, part in _split(value, target).items():
            stats.setdefault(key, {})[stat] = np.asarray(part).tolist()
    (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=4))
    (tmp / "meta/info.json").write_text(json.dumps(info, indent=4))
    meta |= {"layout": target, "relayout_of": str(src)}
    (tmp / DATASET_FILE).write_text(json.dumps(meta, indent=2))
    tmp.rename(out)
    return out
