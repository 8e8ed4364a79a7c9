"""MCAP episodes -> LeRobotDataset v3.0 at 50 fps (zero-order hold, see recorder.align).

Layouts (one dataset each, from the same recordings):
- ftact:     observation.state = 10 joints + 6 wrench (the paper's FTACT; stock ACT trains it)
- act:       observation.state = 10 joints (the baseline: the same data without F/T)
- ftact_env: observation.state = joints, observation.environment_state = wrench
             (its own encoder token in lerobot ACT; normalize ENV with MEAN_STD)
Every layout also carries both cameras, `action`, per-frame `stage` (the
supervisor's detectors) and `stage_truth` (sim judge, -1 without truth).
Our per-episode metadata (source file and its sha256, operator, scenario, bottles,
outcome, stage times, label agreement) is in meta/pnr_episodes.jsonl; an input
whose sha256 is already listed there is not converted again (append, resume). The
dataset is finalized every `checkpoint_every` episodes (recorder.checkpoint), so a
conversion killed outright resumes from there instead of from nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder import checkpoint
from recorder.align import CAMERAS, Aligned, Episode, EpisodeError, align, load_episode
from recorder.dataset_format import (
    DATASET_FILE,
    EPISODES_FILE,
    FPS,
    ROBOT_TYPE,
    features,
    source_file,
    source_path,
)
from recorder.labels import EpisodeLabels, label_episode
from services.fabric.cli import raise_interrupt
from services.observation import ImageError, decode_image, state_vector

log = logging.getLogger(__name__)

CONVERTER_VERSION = 1
WINDOW = 100  # ticks decoded ahead in parallel
QUEUE = 64  # frames buffered per camera encoder


@dataclass
class ConvertOptions:
    out: Path
    repo_id: str = "local/pnr"
    layout: str = "ftact"
    image_size: tuple[int, int] = (480, 640)  # height, width
    max_gap_ms: float = 250.0
    vcodec: str = "h264"
    crf: int = 23
    gop: int = 2  # keyframe interval: lerobot's default, for fast random access in training
    robot_id: str | None = None
    progress: bool = True
    # Finalize (recorder.checkpoint) every this many episodes: a kill loses at most these.
    # Each finalize starts new parquet and video files; 20 keeps 400 episodes in 20 of each.
    checkpoint_every: int = 20
    # An episode the operator marked starts at its first mark: the part before it is a
    # mistake made on purpose (`recorder collect --mistake deep` or `short`), not to be imitated.
    from_mark: bool = False


@dataclass
class FileResult:
    path: Path
    status: str  # converted | skipped | already
    reason: str = ""
    frames: int = 0
    episode_s: float = 0.0
    wall_s: float = 0.0
    labels: dict = field(default_factory=dict)


@dataclass
class ConvertReport:
    out: Path
    results: list[FileResult]
    wall_s: float
    interrupted: bool = False

    @property
    def converted(self) -> list[FileResult]:
        return [r for r in self.results if r.status == "converted"]

    @property
    def skipped(self) -> list[FileResult]:
        return [r for r in self.results if r.status == "skipped"]

    @property
    def realtime_factor(self) -> float | None:
        episode = sum(r.episode_s for r in self.converted)
        return episode / self.wall_s if self.wall_s > 0 and episode > 0 else None


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Converter:
    """Writes episodes into one dataset; create, append and resume are the same path."""

    def __init__(self, opts: ConvertOptions):
        self.opts = opts
        self.features = features(opts.layout, opts.image_size)
        self.ds = None
        self.done: dict[str, dict] = {}  # sha256 -> episode record
        self._pool = ThreadPoolExecutor(max_workers=2)
        self._since_checkpoint = 0  # episodes saved since the dataset was last finalized
        self._open_existing()

    # ------------------------------------------------------------------ dataset
    def _open_existing(self) -> None:
        root = self.opts.out
        if not root.exists():
            return
        info = root / DATASET_FILE
        if not info.is_file():
            raise ValueError(f"{root} exists and is not a dataset written by `recorder convert`")
        meta = json.loads(info.read_text())
        want = {"layout": self.opts.layout, "image_size": list(self.opts.image_size)}
        have = {k: meta.get(k) for k in want}
        if have != want:
            raise ValueError(f"{root} holds layout {have}; this conversion asks for {want}")
        records = self._read_records()
        if not records:  # created by us, nothing saved yet (killed early): start afresh
            shutil.rmtree(root)
            return
        problem = self._check_consistent(len(records))
        if problem:  # killed before a finalize: back to the last checkpoint if there is one
            n = checkpoint.roll_back(root)
            if n is not None:
                self._keep_records(n)
                log.warning(
                    "%s: %s; rolled back to its checkpoint of %d episodes, converting the "
                    "other %d again",
                    root,
                    problem,
                    n,
                    len(records) - n,
                )
                problem = self._check_consistent(n) if n else "no episodes at its checkpoint"
            if not problem:
                records = records[:n]
        if problem:
            aside = root.with_name(f"{root.name}.broken-{time.strftime('%Y%m%d-%H%M%S')}")
            log.warning("%s: %s; moved to %s, reconverting its sources", root, problem, aside)
            root.rename(aside)
            self.rebuild_from = [source_file(r["source"]) for r in records]
            return
        self.done = {r["sha256"]: r for r in records}
        if checkpoint.episodes(root) != len(records):  # e.g. a relayout's output
            checkpoint.save(root, len(records))

    def _keep_records(self, n: int) -> None:
        """Cut our episode records back to the first `n` (a roll back). Atomic: records
        cut short by a kill would read as a dataset with nothing saved, which starts afresh."""
        path = self.opts.out / EPISODES_FILE
        lines = path.read_text().splitlines(keepends=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(lines[:n]))
        os.replace(tmp, path)

    def _read_records(self) -> list[dict]:
        path = self.opts.out / EPISODES_FILE
        if not path.is_file():
            return []
        lines = path.read_text().split("\n")
        records = []
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as err:
                if i < len(lines) - 1:  # only the last, unterminated line can be torn
                    raise ValueError(f"{path} line {i + 1} is not JSON: {err}") from err
                log.warning("%s: a torn last line (killed while writing it) is dropped", path)
                with open(path, "r+b") as f:  # so the next record starts on a line of its own
                    f.truncate(len("\n".join(lines[:i]).encode()) + (1 if i else 0))
        return records

    def _check_consistent(self, n_records: int) -> str | None:
        """A dataset killed before finalize() has unreadable parquet: say so."""
        import pyarrow.parquet as pq
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        try:
            meta = LeRobotDatasetMetadata(self.opts.repo_id, root=self.opts.out)
            for f in sorted((self.opts.out / "data").rglob("*.parquet")):
                pq.ParquetFile(f).metadata  # noqa: B018 - raises on a missing footer
        except Exception as err:  # noqa: BLE001
            return f"unreadable ({type(err).__name__}: {err})"
        if meta.total_episodes != n_records:
            return f"{meta.total_episodes} episodes but {n_records} records"
        return None

    def _dataset(self):
        if self.ds is not None:
            return self.ds
        from lerobot.configs.video import RGBEncoderConfig
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        o = self.opts
        enc = RGBEncoderConfig(vcodec=o.vcodec, crf=o.crf, g=o.gop, preset=_preset(o.vcodec))
        # Streaming: frames go straight to one encoder thread per camera (no PNG files).
        common = dict(
            rgb_encoder=enc,
            streaming_encoding=True,
            encoder_threads=1,
            encoder_queue_maxsize=QUEUE,
        )
        if self.opts.out.exists():
            self.ds = LeRobotDataset.resume(self.opts.repo_id, root=self.opts.out, **common)
        else:
            self.ds = LeRobotDataset.create(
                self.opts.repo_id,
                FPS,
                self.features,
                root=self.opts.out,
                robot_type=ROBOT_TYPE,
                use_videos=True,
                **common,
            )
            (self.opts.out / DATASET_FILE).write_text(
                json.dumps(
                    {
                        "layout": self.opts.layout,
                        "image_size": list(self.opts.image_size),
                        "fps": FPS,
                        "alignment": "zero-order hold on source stamps, ticks = JointState stamps",
                        "converter_version": CONVERTER_VERSION,
                        "stage_labels": {"0": "pick", "1": "press", "2": "place", "3": "done"},
                    },
                    indent=2,
                )
            )
        return self.ds

    def save_checkpoint(self) -> None:
        """Finalize what is written so far: a kill from now on loses only what follows."""
        if self.ds is not None:
            self.ds.finalize()
            self.ds = None
            checkpoint.save(self.opts.out, len(self.done))
        self._since_checkpoint = 0

    def finish(self) -> None:
        self._pool.shutdown(wait=True)
        self.save_checkpoint()

    # ------------------------------------------------------------------ episodes
    def convert_file(self, path: Path, sha: str, on_frames=None) -> FileResult:
        t0 = time.monotonic()
        if sha in self.done:
            return FileResult(path, "already", "already in the dataset")
        try:
            ep = load_episode(path, self.opts.robot_id)
            al = align(ep, self.opts.max_gap_ms, self.opts.from_mark)
            labels = label_episode(ep, al)
        except EpisodeError as err:
            return FileResult(path, "skipped", str(err))
        ds = self._dataset()
        try:
            self._write_frames(ds, ep, al, labels, on_frames)
        except EpisodeError as err:  # e.g. a corrupt JPEG inside a readable file
            ds.clear_episode_buffer()
            return FileResult(path, "skipped", str(err))
        except BaseException:
            ds.clear_episode_buffer()
            raise
        dropped = sum(_encoder(ds)._dropped_frames.values()) if _encoder(ds) else 0
        if dropped:  # cannot happen with the back-pressure in _write_frames; never hide it
            ds.clear_episode_buffer()
            raise RuntimeError(f"video encoder dropped {dropped} frames of {path}")
        ds.save_episode()
        record = self._record(ds.meta.total_episodes - 1, path, sha, ep, al, labels)
        with open(self.opts.out / EPISODES_FILE, "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.done[sha] = record
        self._since_checkpoint += 1
        if self._since_checkpoint >= self.opts.checkpoint_every:
            self.save_checkpoint()
        return FileResult(
            path,
            "converted",
            frames=len(al),
            episode_s=len(al) / FPS,
            wall_s=time.monotonic() - t0,
            labels=labels.summary(),
        )

    def _write_frames(self, ds, ep: Episode, al: Aligned, labels: EpisodeLabels, on_frames) -> None:
        layout = self.opts.layout
        size = self.opts.image_size
        cache: dict[str, dict[int, np.ndarray]] = {c: {} for c in CAMERAS}
        for w0 in range(0, len(al), WINDOW):
            w1 = min(w0 + WINDOW, len(al))
            for cam in CAMERAS:  # decode the window's distinct images in parallel
                need = set(al.images[cam][w0:w1].tolist())
                kept = {i: img for i, img in cache[cam].items() if i in need}
                todo = sorted(need - kept.keys())
                datas = [ep.images[cam].values[i].data for i in todo]
                decoded = self._pool.map(_decode, datas, [size] * len(datas))
                kept.update(zip(todo, decoded, strict=True))
                cache[cam] = kept
            for k in range(w0, w1):
                js = ep.joints.values[al.joints[k]]
                w = ep.wrench.values[al.wrench[k]]
                state, env = state_vector(layout, js.position, w.force, w.torque)
                frame = {
                    "observation.state": state,
                    "action": np.asarray(
                        ep.commands.values[al.action[k]].position, dtype=np.float32
                    ),
                    "stage": np.array([labels.detected[k]], dtype=np.int64),
                    "stage_truth": np.array([labels.truth[k]], dtype=np.int64),
                    "task": ep.task,
                }
                if env is not None:
                    frame["observation.environment_state"] = env
                for cam in CAMERAS:
                    frame[f"observation.images.{cam}"] = cache[cam][int(al.images[cam][k])]
                _wait_for_encoder(ds)
                ds.add_frame(frame)
            if on_frames:
                on_frames(w1 - w0)

    def _record(self, index: int, path: Path, sha: str, ep: Episode, al: Aligned, labels) -> dict:
        m = ep.metadata
        kinds = m.get("bottle_kinds")
        return {
            "episode_index": index,
            "source": source_path(path),
            "sha256": sha,
            "frames": len(al),
            "trimmed_ticks": al.trimmed,
            "from_mark": bool(self.opts.from_mark and ep.marks),
            "session_id": m.get("session_id"),
            "robot_id": m.get("robot_id"),
            "operator": m.get("operator"),
            "source_kind": m.get("source"),
            "scenario_seed": _int(m.get("scenario_seed")),
            "scenario_split": m.get("scenario_split"),
            "scenario_variation": m.get("scenario_variation"),
            "scene": {k.removeprefix("scene_"): _json(v) for k, v in m.items() if k[:6] == "scene_"}
            or None,
            "bottle_kinds": json.loads(kinds) if kinds else None,
            "outcome": m.get("outcome"),
            "task": ep.task,
            "stages": labels.summary(),
        }


def _json(text: str):
    """A metadata value back to what was recorded (strings were stored as they are)."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def _decode(data: bytes, size: tuple[int, int]) -> np.ndarray:
    try:
        return decode_image(data, size)
    except ImageError as err:
        raise EpisodeError(str(err)) from None


def _encoder(ds):
    return getattr(ds.writer, "_streaming_encoder", None)


def _wait_for_encoder(ds) -> None:
    """Back-pressure: lerobot's streaming encoder drops frames when its queue is full
    (right for live capture, wrong for conversion), so wait for room instead."""
    enc = _encoder(ds)
    queues = getattr(enc, "_frame_queues", {}) if enc else {}
    while any(q.qsize() >= QUEUE - 2 for q in queues.values()):
        time.sleep(0.002)


def _quiet_libraries() -> None:
    import av
    import datasets

    av.logging.set_level(av.logging.ERROR)  # libx264 prints a summary per file otherwise
    datasets.disable_progress_bars()


def _preset(vcodec: str) -> int | str | None:
    return {"h264": "ultrafast", "hevc": "ultrafast", "libsvtav1": 12}.get(vcodec)


def _int(v: str | None) -> int | None:
    try:
        return int(v) if v not in (None, "", "None") else None
    except ValueError:
        return None


def convert(inputs: list[Path], opts: ConvertOptions) -> ConvertReport:
    """Convert every input that is not already in the dataset; finalize whatever happens."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    t0 = time.monotonic()
    _quiet_libraries()
    conv = Converter(opts)
    rebuild = getattr(conv, "rebuild_from", [])
    files = list(dict.fromkeys([*(p for p in rebuild if p.is_file()), *inputs]))
    results: list[FileResult] = []
    interrupted = False
    # Ctrl-C / SIGTERM raise KeyboardInterrupt, and are also remembered: library code the
    # signal lands in may swallow the exception (seen once in CI: a SIGINT during an
    # episode and the conversion ran to the end), so it is raised again at the next frame
    # batch or file, where only this code runs.
    asked = {"stop": False}

    def on_signal(signum: int, frame) -> None:
        asked["stop"] = True
        raise_interrupt(signum, frame)

    def check() -> None:
        if asked["stop"]:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_signal)
    previous_int = signal.signal(signal.SIGINT, on_signal)
    progress = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not opts.progress,
        transient=True,
    )
    try:
        with progress:
            overall = progress.add_task("episodes", total=len(files))
            seen: set[str] = set()
            for path in files:
                check()
                if not path.is_file():
                    results.append(FileResult(path, "skipped", "no such file"))
                    continue
                sha = file_sha256(path)
                if sha in seen:
                    results.append(FileResult(path, "already", "duplicate input"))
                    continue
                seen.add(sha)
                frames = progress.add_task(path.name[-40:], total=None)

                def advanced(n: int, task=frames) -> None:
                    progress.advance(task, n)
                    check()

                res = conv.convert_file(path, sha, on_frames=advanced)
                progress.remove_task(frames)
                results.append(res)
                if res.status == "skipped":
                    log.warning("skipped %s: %s", path, res.reason)
                progress.advance(overall)
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: finishing the dataset with the episodes converted so far")
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
        conv.finish()
    return ConvertReport(opts.out, results, time.monotonic() - t0, interrupted)


def print_report(report: ConvertReport) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"converted into {report.out}")
    table.add_column("file", overflow="fold")
    for col in ("status", "frames", "stages (detected s)", "agreement", "reason"):
        table.add_column(col)
    for r in report.results:
        det = r.labels.get("detected", {}) if r.labels else {}
        stages = " ".join(f"{k[:2]}={v:.1f}" for k, v in det.items() if v is not None)
        agree = r.labels.get("agreement") if r.labels else None
        table.add_row(
            r.path.name,
            r.status,
            str(r.frames or ""),
            stages,
            "" if agree is None else f"{agree:.0%}",
            r.reason,
        )
    console = Console()
    console.print(table)
    n_frames = sum(r.frames for r in report.converted)
    rtf = report.realtime_factor
    console.print(
        f"{len(report.converted)} converted, {len(report.skipped)} skipped, "
        f"{sum(r.status == 'already' for r in report.results)} already there; "
        f"{n_frames} frames in {report.wall_s:.1f} s"
        + (f" ({rtf:.1f}x real time)" if rtf else "")
        + (" - INTERRUPTED, rerun the same command to resume" if report.interrupted else "")
    )
