"""`recorder record`: every key of a robot into one MCAP file per episode.

Episodes are bounded by TeleopSession start/stop, by a recovery's created/finished
events, or by --duration. Zenoh's threads only queue the bytes; one writer thread
validates, converts images to foxglove.CompressedImage JSON and writes, flushing
at least every `flush_s` so a SIGKILL loses at most that much.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import zenoh

import schemas as s
from recorder.mcap_io import DESCRIPTION_ATTACHMENT, EpisodeWriter
from recorder.settings import RecorderSettings
from schemas import keys
from services.fabric import declare_alive, open_session
from services.robot_model import fetch_description

log = logging.getLogger(__name__)


def software_version() -> str:
    try:
        return version("pnr")
    except PackageNotFoundError:
        return "unknown"


def key_patterns(rid: str) -> list[str]:
    return [
        f"robot/{rid}/**",
        f"teleop/{rid}/**",
        f"handover/{rid}/**",
        f"policy/{rid}/**",
        f"supervisor/{rid}/**",
    ]


@dataclass
class KeyStats:
    count: int = 0
    gaps: int = 0
    last_seq: dict[str, int] = field(default_factory=dict)
    window: int = 0


# Stamps below this are a lockstep robot's simulation time, not Unix time (1973-03-03)
SIM_TIME_BELOW_NS = 10**17


@dataclass
class Episode:
    writer: EpisodeWriter
    label: str
    started_ns: int
    meta: dict[str, object]
    sim_offset_ns: int | None = None  # Unix minus sim time, fixed at the first sim stamp


class Recorder:
    def __init__(self, settings: RecorderSettings):
        self.s = settings
        self.rid = settings.robot_id
        out = Path(settings.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise SystemExit(f"recorder: cannot create output folder {out}: {err}") from None
        if not os.access(out, os.W_OK):
            raise SystemExit(f"recorder: output folder {out} is not writable")
        self.out = out
        self.queue: deque = deque()
        self.queued_bytes = 0  # payload bytes in the queue (capped by queue_max_bytes)
        self.cond = threading.Condition()
        self.episode_lock = threading.RLock()  # the writer thread and the keyboard
        self.stop_event = threading.Event()
        self.dropped = 0
        self.rejected = 0
        self.stats: dict[str, KeyStats] = {}
        self.latest: dict[str, tuple] = {}
        self.episode: Episode | None = None
        self.files: list[Path] = []
        self.failed: str | None = None
        self.kinds: list[str] | None = None
        self.scene: s.SceneTruth | None = None  # the sim's store variation, from truth
        self.z = open_session(settings.zenoh)
        self.subs = [self.z.declare_subscriber(p, self._on_sample) for p in key_patterns(self.rid)]
        self.token = declare_alive(self.z, "recorder", self.rid)
        self.writer_thread = threading.Thread(target=self._write_loop, daemon=True)
        self.description: s.RobotDescription | None = None  # the robot's, once it answers
        threading.Thread(target=self._describe, daemon=True, name="describe").start()

    def _describe(self) -> None:
        """Ask the robot for its description until it answers: every episode carries it,
        so offline tools build the robot's body from the file, as live clients do."""
        while self.description is None and not self.stop_event.is_set():
            try:
                self.description = fetch_description(self.z, self.rid, timeout=5.0)
            except Exception as err:  # noqa: BLE001 - not up yet, or not allowed: retry
                log.debug("no description from %s yet: %s", self.rid, err)
                self.stop_event.wait(1.0)

    # ---------------------------------------------------------------- intake (Zenoh threads)
    def _on_sample(self, smp: zenoh.Sample) -> None:
        if smp.kind != zenoh.SampleKind.PUT:
            return
        att = smp.attachment
        info = smp.source_info
        item = (
            str(smp.key_expr),
            smp.payload.to_bytes(),
            att.to_bytes() if att is not None else None,
            time.time_ns(),
            str(info.source_id) if info is not None else "",
        )
        size = len(item[1]) + len(item[2] or b"")
        with self.cond:
            full = len(self.queue) >= self.s.queue_max
            if full or self.queued_bytes + size > self.s.queue_max_bytes:
                self.dropped += 1  # a stalled disk must not take the memory with it
                return
            self.queue.append(item)
            self.queued_bytes += size
            self.cond.notify()

    # ---------------------------------------------------------------- episodes
    def open_episode(self, label: str, meta: dict[str, object]) -> None:
        if self.episode is not None:
            self.close_episode("superseded by a new episode")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = self.out / f"{self.rid}_{stamp}_{_safe(label)}.mcap"
        n = 1
        while path.exists():  # the same label in the same second: a new file, not over it
            path = self.out / f"{self.rid}_{stamp}_{_safe(label)}-{n}.mcap"
            n += 1
        try:
            writer = EpisodeWriter(path, self.s.chunk_size)
        except OSError as err:
            self._fail(f"cannot open {path}: {err}")
            return
        meta = {"robot_id": self.rid, "software_version": software_version(), **meta}
        self.episode = Episode(writer, label, time.time_ns(), meta)
        self.files.append(path)
        log.info("episode %s -> %s", label, path)
        try:
            writer.metadata("episode_start", meta)
            if self.s.preroll:  # zero-order hold needs a first sample of every stream
                for item in list(self.latest.values()):
                    self._write(*item)
        except OSError as err:
            self._fail(f"write failed: {err}")

    def close_episode(self, reason: str, outcome: str | None = None) -> Path | None:
        ep = self.episode
        if ep is None:
            return None
        self.episode = None
        meta = {
            **ep.meta,
            "stop_reason": reason,
            "started_ns": ep.started_ns,
            "stopped_ns": time.time_ns(),
            "recorder_dropped": self.dropped,
            "recorder_rejected": self.rejected,
            "messages": ep.writer.messages,
            "time_base": "log_time: receive time; publish_time: source stamp, Unix epoch",
        }
        if ep.sim_offset_ns is not None:
            meta["sim_time_offset_ns"] = ep.sim_offset_ns  # publish_time - sim stamp
        if outcome is not None:
            meta["outcome"] = outcome
        if self.kinds is not None:
            meta.setdefault("bottle_kinds", self.kinds)
        if self.scene is not None:
            meta.update({f"scene_{k}": v for k, v in self.scene.model_dump().items()})
        desc = self.description
        if desc is not None:
            meta["robot_description_sha256"] = desc.sha256
        try:
            if desc is not None:
                ep.writer.attach(DESCRIPTION_ATTACHMENT, "application/json", s.encode(desc))
            ep.writer.metadata("episode", meta)
            ep.writer.finish()
        except OSError as err:
            self._fail(f"finishing {ep.writer.path} failed: {err}")
        log.info("episode %s closed (%s): %d messages", ep.label, reason, ep.writer.messages)
        return ep.writer.path

    def _fail(self, text: str) -> None:
        self.failed = text
        log.error("recorder: %s (the file is valid up to the last flush; `recorder repair`)", text)
        ep, self.episode = self.episode, None
        if ep is not None:
            try:
                ep.writer.finish()
            except Exception:  # the disk is full: the file stays repairable
                pass

    # ---------------------------------------------------------------- writer thread
    def _write_loop(self) -> None:
        last_flush = time.monotonic()
        while not (self.stop_event.is_set() and not self.queue):
            with self.cond:
                if not self.queue:
                    self.cond.wait(0.1)
                batch = list(self.queue)
                self.queue.clear()
                self.queued_bytes = 0
            with self.episode_lock:
                for item in batch:
                    try:
                        self._handle(*item)
                    except Exception as err:  # noqa: BLE001 - one message must not stop it
                        self.rejected += 1
                        log.warning("could not record a message on %s: %s", item[0], err)
                if self.episode is not None and time.monotonic() - last_flush >= self.s.flush_s:
                    try:
                        self.episode.writer.flush()
                    except OSError as err:
                        self._fail(f"flush failed: {err}")
                    last_flush = time.monotonic()

    def _handle(self, key: str, payload: bytes, att: bytes | None, recv_ns: int, src: str):
        topic = keys.topic_for_key(key, self.rid)
        if topic is None:
            return
        try:
            msg = s.from_wire(topic.model, payload, att)
        except s.DecodeError as err:
            self.rejected += 1
            if self.rejected <= 10:
                log.warning("rejected %s: %s", key, err)
            return
        st = self.stats.setdefault(key, KeyStats())
        st.count += 1
        st.window += 1
        last = st.last_seq.get(src)
        if last is not None and msg.seq > last + 1:
            st.gaps += msg.seq - last - 1
        st.last_seq[src] = msg.seq
        data = payload if topic.model is not s.CompressedImage else s.encode(msg)
        item = (key, topic.model, data, recv_ns, msg.stamp_ns)
        self.latest[key] = item
        if isinstance(msg, s.SimTruth):
            self.kinds = [o.kind for o in msg.objects]
            self.scene = msg.scene
        self._episode_control(msg)
        if self.episode is not None:
            try:
                self._write(*item)
            except OSError as err:
                self._fail(f"write failed: {err}")

    def _write(self, key, model, data, recv_ns, pub_ns) -> None:
        """publish_time is the source stamp on the Unix epoch: a lockstep robot's sim-time
        stamps are moved onto it by one offset per episode (in the episode metadata), so
        one file has one time base and intervals between robot messages stay exact."""
        ep = self.episode
        assert ep is not None
        if pub_ns < SIM_TIME_BELOW_NS:
            if ep.sim_offset_ns is None:
                ep.sim_offset_ns = recv_ns - pub_ns
            pub_ns += ep.sim_offset_ns
        ep.writer.add(key, model, data, recv_ns, pub_ns)

    def _episode_control(self, msg: s.Message) -> None:
        if isinstance(msg, s.TeleopSession):
            if msg.event == s.TeleopEvent.START:
                # A session that starts inside a recovery is the operator's intervention:
                # only what the operator did, marked so (HG-DAgger style data)
                during = self.episode.meta.get("recovery_id") if self.episode else None
                self.open_episode(
                    msg.session_id,
                    {
                        "session_id": msg.session_id,
                        "operator": msg.operator,
                        "task": msg.task,
                        "source": "intervention" if during else "teleop",
                        **({"recovery_id": during} if during else {}),
                        **{f"{k}": v for k, v in msg.metadata.items()},
                    },
                )
            elif msg.event == s.TeleopEvent.STOP and self.episode is not None:
                self.close_episode(
                    "teleop session stopped", msg.outcome.value if msg.outcome else None
                )
        elif isinstance(msg, s.RecoveryEvent):
            if msg.kind == s.RecoveryEventKind.CREATED and self.episode is None:
                self.open_episode(
                    f"recovery-{msg.recovery_id}",
                    {
                        "recovery_id": msg.recovery_id,
                        "source": "recovery",
                        "task": "fallen_bottle recovery",
                    },
                )
            elif msg.kind == s.RecoveryEventKind.FINISHED and self.episode is not None:
                if self.episode.label == f"recovery-{msg.recovery_id}":
                    self.close_episode("recovery finished", msg.state.value)

    # ---------------------------------------------------------------- run
    def status_line(self, dt: float) -> str:
        rates = " ".join(
            f"{k.split('/', 2)[-1]}={st.window / dt:.0f}" for k, st in sorted(self.stats.items())
        )
        for st in self.stats.values():
            st.window = 0
        ep = self.episode
        where = f"{ep.writer.path.name} {ep.writer.messages} msgs" if ep else "idle"
        gaps = sum(st.gaps for st in self.stats.values())
        return (
            f"[rec] {where} | {rates} | gaps {gaps} dropped {self.dropped} "
            f"rejected {self.rejected}" + (f" | ERROR {self.failed}" if self.failed else "")
        )

    def run(self, duration_s: float | None = None) -> list[Path]:
        if duration_s is not None:
            self.open_episode("manual", {"source": "cli", "task": "manual recording"})
        self.writer_thread.start()
        print(f"recorder {self.rid} ready -> {self.out}", flush=True)
        if sys.stdin is not None and sys.stdin.isatty():
            print("press Enter to start / stop a manual episode", file=sys.stderr)
            threading.Thread(target=self._keys, daemon=True).start()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        last = time.monotonic()
        while not self.stop_event.wait(0.2):
            now = time.monotonic()
            if now - last >= 1.0:
                line = self.status_line(now - last)
                if sys.stderr.isatty():
                    print("\r" + line[:200], end="", file=sys.stderr, flush=True)
                else:
                    log.info(line)
                last = now
            if t_end is not None and now >= t_end:
                break
        self.stop()
        return self.files

    def _keys(self) -> None:
        """Enter toggles a manual episode (for an operator at the terminal)."""
        for _ in sys.stdin:
            with self.episode_lock:
                if self.episode is None:
                    self.open_episode("manual", {"source": "keyboard", "task": "manual"})
                else:
                    self.close_episode("stopped at the keyboard")

    def stop(self) -> None:
        self.stop_event.set()
        if self.writer_thread.is_alive():
            self.writer_thread.join(timeout=10)
        self.close_episode("recorder stopped")

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.token.undeclare()
        self.z.close()


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)[:64]
