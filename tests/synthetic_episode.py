"""Synthetic episode MCAPs with known stamps at the paper's four rates.

Every sample's value encodes its own stamp, so a test can tell exactly which
sample a converted frame holds. Images are solid gray levels, one of LEVELS per
image index, robust to JPEG and video compression.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

import schemas as s
from recorder.mcap_io import EpisodeWriter
from schemas import keys
from sim_robot.model.robot import HOME

RID = "ghost-01"
MS = 1_000_000
T0 = 1_000 * MS  # episode starts at sim time 1 s
LEVELS = np.array([30, 60, 90, 120, 150, 180, 210, 240])
RATES = {"joints": 50, "wrench": 40, "gripper": 30, "head": 10}


def stamps(rate: float, seconds: float) -> np.ndarray:
    n = int(seconds * rate)
    return T0 + np.round(np.arange(n) * 1e9 / rate).astype(np.int64)


def level_of(index: int) -> int:
    return int(LEVELS[index % len(LEVELS)])


def jpeg(level: int, shape: tuple[int, int]) -> bytes:
    img = np.full((*shape, 3), level, np.uint8)
    return cv2.imencode(".jpg", img)[1].tobytes()


def joint_value(stamp: int) -> list[float]:
    """Near the robot's home pose, so a policy trained on it commands sane targets."""
    t = (stamp - T0) / 1e9
    return [float(HOME[j]) + 0.001 * t + 0.0001 * j for j in range(s.N_JOINTS)]


def wrench_value(stamp: int) -> tuple[list[float], list[float]]:
    t = (stamp - T0) / 1e9
    return [t, -t, 2 * t], [0.1 * t, 0.2 * t, 0.3 * t]


def command_value(stamp: int) -> list[float]:
    return [v + 0.002 for v in joint_value(stamp)]


def write_episode(
    path: Path,
    seconds: float = 2.0,
    *,
    without: tuple[str, ...] = (),
    gap_s: tuple[str, float, float] | None = None,  # (stream, from_s, to_s) silent
    late_wrench_ms: float | None = None,  # one extra wrench sample this long after tick 10
    seed: int = 0,
    outcome: str = "success",
    description: bytes | None = None,  # attached as the recorder attaches the robot's
) -> Path:
    """Write an episode the way the recorder does (JSON messages, metadata)."""
    w = EpisodeWriter(path)
    msgs: list[tuple[int, str, type, bytes]] = []

    def silent(stream: str, stamp: int) -> bool:
        if stream in without:
            return True
        if gap_s and gap_s[0] == stream:
            return T0 + gap_s[1] * 1e9 <= stamp < T0 + gap_s[2] * 1e9
        return False

    for i, st in enumerate(stamps(RATES["joints"], seconds)):
        st = int(st)
        if not silent("joints", st):
            q = joint_value(st)
            js = s.JointState(
                stamp_ns=st, position=q, velocity=[0.0] * 10, effort=[0.0] * 10, tick=i
            )
            msgs.append((st, keys.joints(RID), s.JointState, s.encode(js)))
        if not silent("commands", st):
            cmd = s.JointCommand(
                stamp_ns=st, position=command_value(st), source="teleop", sender="op", tick=i
            )
            msgs.append((st, keys.cmd_joints(RID), s.JointCommand, s.encode(cmd)))
    wrench_stamps = list(stamps(RATES["wrench"], seconds))
    if late_wrench_ms is not None:
        wrench_stamps.append(T0 + 10 * 20 * MS + int(late_wrench_ms * MS))
    for st in wrench_stamps:
        st = int(st)
        if not silent("wrench", st):
            f, tq = wrench_value(st)
            msgs.append(
                (
                    st,
                    keys.wrench(RID),
                    s.Wrench,
                    s.encode(s.Wrench(stamp_ns=st, force=f, torque=tq)),
                )
            )
    for cam, key, shape in (
        ("gripper", keys.camera_gripper(RID), (48, 64)),
        ("head", keys.camera_head(RID), (48, 128)),
    ):
        for i, st in enumerate(stamps(RATES[cam], seconds)):
            st = int(st)
            if not silent(cam, st):
                img = s.CompressedImage.make(st, cam, jpeg(level_of(i + seed), shape))
                msgs.append((st, key, s.CompressedImage, s.encode(img)))
    w.metadata(
        "episode_start",
        {
            "robot_id": RID,
            "operator": "synthetic",
            "task": "synthetic task",
            "scenario_seed": seed,
            "scenario_split": "trained",
        },
    )
    for st, key, model, data in sorted(msgs, key=lambda m: m[0]):
        w.add(key, model, data, st, st)
    w.metadata("episode", {"robot_id": RID, "outcome": outcome, "operator": "synthetic"})
    if description is not None:
        w.attach("robot_description.json", "application/json", description)
    w.finish()
    return path


def expected_index(rate_stamps: np.ndarray, tick: int) -> int:
    """Zero-order hold: the latest sample stamped at or before the tick."""
    return int(np.searchsorted(rate_stamps, tick, side="right") - 1)
