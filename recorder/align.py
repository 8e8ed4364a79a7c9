"""Episode MCAP -> per-tick zero-order-hold view: what the policy saw at each tick.

Ticks are the robot's 50 Hz control ticks, opened by its JointState messages. At
each tick every other stream contributes its latest sample whose source stamp is
at or before the tick's stamp, never a later one (a sample stamped 1 ms after a
tick first shows at the next tick). The action at a tick is the joint command the
robot applied until the next tick: the last command stamped before the next tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import schemas as s
from recorder.mcap_io import DESCRIPTION_ATTACHMENT, McapFile
from schemas import CONTROL_PERIOD_S, DEFAULT_TASK, keys

TICK_NS = round(CONTROL_PERIOD_S * 1e9)
CAMERAS = ("head", "gripper")


class EpisodeError(Exception):
    """The episode cannot be converted; the message says why."""


@dataclass
class Stream:
    """One stream's samples sorted by source stamp."""

    stamps: np.ndarray  # int64 ns
    values: list

    def zoh(self, ticks: np.ndarray) -> np.ndarray:
        """Index of the latest sample stamped at or before each tick (-1 if none)."""
        return np.searchsorted(self.stamps, ticks, side="right") - 1

    def max_gap_ns(self, start: int, end: int) -> int:
        inside = self.stamps[(self.stamps >= start) & (self.stamps <= end)]
        edges = np.concatenate([[start], inside, [end]])
        return int(np.max(np.diff(edges))) if len(edges) > 1 else 0


@dataclass
class Episode:
    path: Path
    metadata: dict[str, str]
    joints: Stream  # JointState
    wrench: Stream  # Wrench
    commands: Stream  # JointCommand
    images: dict[str, Stream]  # camera -> CompressedImage
    truth: Stream  # SimTruth (may be empty: real robots have none)
    task: str
    description: s.RobotDescription | None = None  # the robot's, as recorded with it
    # the JointState stamps at which the operator marked a moment (menu), in order
    marks: list[int] = field(default_factory=list)


def recorded_description(f: McapFile) -> s.RobotDescription | None:
    """The robot description the recorder attached to the file; None for files from
    before it did (their tools use the cached copy). One whose hash does not match is an
    error, as it is when a robot sends it."""
    try:
        data = f.attachment(DESCRIPTION_ATTACHMENT)
    except Exception as err:  # noqa: BLE001 - a damaged summary section
        raise EpisodeError(f"unreadable attachments ({type(err).__name__}: {err})") from None
    if data is None:
        return None
    try:
        desc = s.decode(s.RobotDescription, data)
    except s.DecodeError as err:
        raise EpisodeError(f"its robot description does not decode: {err}") from None
    if not desc.verified():
        raise EpisodeError("its robot description's sha256 does not match its content")
    return desc


@dataclass
class Aligned:
    """Index arrays into an Episode's streams, one entry per kept tick."""

    ticks: np.ndarray  # int64 ns, the JointState stamps
    joints: np.ndarray
    wrench: np.ndarray
    images: dict[str, np.ndarray]
    action: np.ndarray  # index into commands: the command applied during the tick
    truth: np.ndarray
    trimmed: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ticks)


def owned_commands(commands: Stream, status: Stream) -> Stream:
    """Only the control owner's commands: those moved the robot, so only they are actions.
    Anyone allowed to put on the key could otherwise write training data. The owner of a
    command is named by the robot's status before it, or the next one (a claim's first
    commands come before its status); an episode without status keeps them all."""
    if not len(status.stamps) or not len(commands.stamps):
        return commands
    owners = [m.owner for m in status.values]
    i = np.searchsorted(status.stamps, commands.stamps, side="right") - 1
    keep = [
        k
        for k, cmd in enumerate(commands.values)
        if cmd.sender in (owners[max(i[k], 0)], owners[min(i[k] + 1, len(owners) - 1)])
    ]
    return Stream(commands.stamps[keep], [commands.values[k] for k in keep])


def load_episode(path: Path, robot_id: str | None = None) -> Episode:
    """Read an episode file; EpisodeError if it is unreadable or not one robot's episode."""

    def unreadable(err: Exception) -> EpisodeError:  # truncated, or not an MCAP at all
        return EpisodeError(f"unreadable MCAP ({type(err).__name__}: {err}); try `recorder repair`")

    try:
        f = McapFile(path)
    except Exception as err:  # noqa: BLE001
        raise unreadable(err) from None
    with f:
        try:
            meta_all = f.metadata()
        except Exception as err:  # noqa: BLE001
            raise unreadable(err) from None
        return _read_episode(f, meta_all, robot_id)


def _read_episode(f: McapFile, meta_all: dict, robot_id: str | None) -> Episode:
    meta = {**meta_all.get("episode_start", {}), **meta_all.get("episode", {})}
    rid = robot_id or meta.get("robot_id") or s.keys.DEFAULT_ROBOT_ID
    want = {
        keys.joints(rid): ("joints", s.JointState),
        keys.wrench(rid): ("wrench", s.Wrench),
        keys.cmd_joints(rid): ("commands", s.JointCommand),
        keys.camera_head(rid): ("head", s.CompressedImage),
        keys.camera_gripper(rid): ("gripper", s.CompressedImage),
        keys.sim_truth(rid): ("truth", s.SimTruth),
        keys.status(rid): ("status", s.RobotStatus),
    }
    raw: dict[str, list[tuple[int, object]]] = {name: [] for name, _ in want.values()}
    session_key = keys.teleop_session(rid)
    marked_after: list[int] = []  # a mark's place: the JointStates received before it
    try:
        for rec in f.messages():
            if rec.key == session_key:  # stamped on another clock than a lockstep robot's
                try:
                    if s.decode(s.TeleopSession, rec.data).event == s.TeleopEvent.MARK:
                        marked_after.append(len(raw["joints"]))
                except s.DecodeError:
                    pass
                continue
            hit = want.get(rec.key)
            if hit is None:
                continue
            name, model = hit
            try:
                msg = s.decode(model, rec.data)
            except s.DecodeError:
                continue  # the recorder only writes valid messages; skip any that are not
            raw[name].append((msg.stamp_ns, msg))
    except Exception as err:  # noqa: BLE001 - corrupt chunk, truncated file
        raise EpisodeError(
            f"corrupt MCAP ({type(err).__name__}: {err}); try `recorder repair`"
        ) from None

    def stream(name: str) -> Stream:
        items = sorted(raw[name], key=lambda x: x[0])
        return Stream(np.array([t for t, _ in items], dtype=np.int64), [m for _, m in items])

    joints = stream("joints")
    return Episode(
        path=f.path,
        metadata=meta,
        joints=joints,
        wrench=stream("wrench"),
        commands=owned_commands(stream("commands"), stream("status")),
        images={c: stream(c) for c in CAMERAS},
        truth=stream("truth"),
        task=meta.get("task") or DEFAULT_TASK,
        description=recorded_description(f),
        marks=[int(joints.stamps[n]) for n in marked_after if n < len(joints.stamps)],
    )


def align(ep: Episode, max_gap_ms: float = 250.0, from_mark: bool = False) -> Aligned:
    """Zero-order-hold indices for every kept tick; EpisodeError if a stream is missing.
    `from_mark`: an episode the operator marked starts at its first mark (what came
    before is a mistake made on purpose, `recorder collect --mistake deep` or `short`)."""
    required = {
        "joints": ep.joints,
        "wrench": ep.wrench,
        "commands": ep.commands,
        **{f"camera {c}": ep.images[c] for c in CAMERAS},
    }
    for name, st in required.items():
        if len(st.stamps) == 0:
            raise EpisodeError(f"no {name} messages")
    ticks = ep.joints.stamps
    idx = {name: st.zoh(ticks) for name, st in required.items()}
    # Action of tick k: the last command stamped before tick k+1 opened.
    nxt = np.append(ticks[1:], ticks[-1] + TICK_NS)
    action = np.searchsorted(ep.commands.stamps, nxt, side="left") - 1
    have_all = np.all([i >= 0 for n, i in idx.items() if n != "commands"], axis=0)
    answered = (action >= 0) & (ep.commands.stamps[np.maximum(action, 0)] >= ticks)
    first = int(np.argmax(have_all & answered)) if np.any(have_all & answered) else None
    if first is None:
        raise EpisodeError("no tick has every stream and a command")
    if from_mark and ep.marks:
        first = max(first, int(np.searchsorted(ticks, ep.marks[0], side="left")))
    last = len(ticks) - 1 - int(np.argmax(answered[::-1]))
    if last < first:
        raise EpisodeError("no commanded ticks")
    start, end = int(ticks[first]), int(ticks[last])
    limit = int(max_gap_ms * 1e6)
    for name, st in required.items():
        gap = st.max_gap_ns(start, end)
        if gap > limit:
            raise EpisodeError(
                f"{name} missing for {gap / 1e6:.0f} ms (tolerance {max_gap_ms:.0f})"
            )
    keep = slice(first, last + 1)
    return Aligned(
        ticks=ticks[keep],
        joints=np.arange(len(ticks))[keep],
        wrench=idx["wrench"][keep],
        images={c: idx[f"camera {c}"][keep] for c in CAMERAS},
        action=action[keep],
        truth=ep.truth.zoh(ticks[keep]) if len(ep.truth.stamps) else np.full(last + 1 - first, -1),
        trimmed={"head": first, "tail": len(ticks) - 1 - last},
    )
