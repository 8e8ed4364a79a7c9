"""A converted dataset's last finalized state, and the way back to it after a kill.

lerobot closes a dataset's parquet files (frames, episode metadata) only at finalize():
a conversion killed before that (SIGKILL, the end of a session, a power cut) leaves them
without a footer, unreadable, and every episode in them is lost; on 2026-12-18 that was
373 campaign episodes, two hours of conversion. So the converter finalizes every few
episodes and records here which files were complete. lerobot's resume never reopens a
closed data, episode-metadata or video file (it starts the next file index), so deleting
the files written since and restoring the metadata that lerobot rewrites in place (info,
stats, tasks) gives back exactly the dataset of the checkpoint.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

MANIFEST = "meta/pnr_checkpoint.json"
SNAPSHOT = "pnr_checkpoint-"  # meta/pnr_checkpoint-000040/: the rewritten files at 40 episodes
WRITTEN_ONCE = ("data", "videos", "meta/episodes")  # files lerobot never reopens once closed
REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")


def _files(root: Path) -> dict[str, int]:
    """Each written-once file's size, by path relative to the dataset."""
    return {
        str(p.relative_to(root)): p.stat().st_size
        for d in WRITTEN_ONCE
        for p in sorted((root / d).rglob("*"))
        if p.is_file()
    }


def save(root: Path, episodes: int) -> None:
    """Record the finalized dataset in `root`, which holds `episodes` episodes."""
    meta = root / "meta"
    snap = meta / f"{SNAPSHOT}{episodes:06d}"
    part = snap.with_name(snap.name + ".partial")
    shutil.rmtree(part, ignore_errors=True)
    part.mkdir()
    for rel in REWRITTEN:
        if (root / rel).is_file():
            shutil.copy2(root / rel, part / Path(rel).name)
    shutil.rmtree(snap, ignore_errors=True)
    part.rename(snap)
    manifest = {"episodes": episodes, "snapshot": snap.name, "files": _files(root)}
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, root / MANIFEST)  # the switch to the new checkpoint is this one rename
    for old in meta.glob(f"{SNAPSHOT}*"):
        if old.name != snap.name:
            shutil.rmtree(old, ignore_errors=True)


def episodes(root: Path) -> int | None:
    """How many episodes the checkpoint holds (None: no checkpoint)."""
    try:
        return int(json.loads((root / MANIFEST).read_text())["episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def roll_back(root: Path) -> int | None:
    """Return `root` to its checkpoint; the episodes it then holds, or None if it cannot."""
    try:
        manifest = json.loads((root / MANIFEST).read_text())
        kept: dict[str, int] = manifest["files"]
        snap = root / "meta" / manifest["snapshot"]
        n = int(manifest["episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    have = _files(root)
    changed = [rel for rel, size in kept.items() if have.get(rel) != size]
    if changed or not snap.is_dir():
        log.warning("%s: the checkpoint's files changed (%s); cannot roll back", root, changed[:3])
        return None
    for rel in sorted(have.keys() - kept.keys()):
        (root / rel).unlink()
    for rel in REWRITTEN:
        saved = snap / Path(rel).name
        if saved.is_file():
            shutil.copy2(saved, root / rel)
        elif (root / rel).is_file():
            (root / rel).unlink()
    return n
