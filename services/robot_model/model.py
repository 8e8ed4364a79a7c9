"""A RobotDescription turned into a MuJoCo model with named frames and limits."""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco
import numpy as np
import zenoh

from schemas import RobotDescription, RobotDescriptionRequest, decode, keys
from services.fabric import query

CACHE = Path(__file__).with_name("ghost.json")


def fetch_description(session: zenoh.Session, rid: str, timeout: float = 30.0) -> RobotDescription:
    """Ask the robot for its description (retried until `timeout`: the robot may still be
    starting); refuses one whose content hash does not match."""
    desc = query(session, keys.description(rid), RobotDescriptionRequest(), RobotDescription,
                 timeout=timeout)  # fmt: skip
    if not desc.verified():
        raise ValueError(f"robot {rid} sent a description whose sha256 does not match")
    return desc


@functools.cache
def cached_description() -> RobotDescription:
    """Ghost's description as the sim robot answers it, for tools with no robot to ask
    (replaying recorded episodes, benchmarks)."""
    return decode(RobotDescription, CACHE.read_bytes())


class RobotModel:
    """Joint layout, limits and frames of one robot; FK on its own MJCF."""

    def __init__(self, desc: RobotDescription):
        self.desc = desc
        self.model = mujoco.MjModel.from_xml_string(desc.mjcf)
        self.data = mujoco.MjData(self.model)
        self.joint_names = [j.name for j in desc.joints]
        self.lower = np.array([j.lower for j in desc.joints])
        self.upper = np.array([j.upper for j in desc.joints])
        self.vmax = np.array([j.velocity for j in desc.joints])
        self.home = np.array(desc.home)
        self.finger_open = desc.finger_open
        self.qadr = np.array(
            [self.model.jnt_qposadr[self.model.joint(n).id] for n in self.joint_names]
        )
        self._tool = self.model.site(desc.tool_frame).id
        self._ft = self.model.site(desc.ft_frame).id

    @classmethod
    def cached(cls) -> RobotModel:
        return cls(cached_description())

    @classmethod
    def fetch(cls, session: zenoh.Session, rid: str, timeout: float = 30.0) -> RobotModel:
        return cls(fetch_description(session, rid, timeout))

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """The model's full qpos for the joint vector q."""
        full = self.model.qpos0.copy()
        full[self.qadr] = q
        return full

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool position (3,), tool rotation (3, 3) and F/T sensor rotation (3, 3, sensor to
        world) at joint vector q."""
        self.data.qpos[:] = self.qpos(q)
        mujoco.mj_kinematics(self.model, self.data)
        return (
            self.data.site_xpos[self._tool].copy(),
            self.data.site_xmat[self._tool].reshape(3, 3).copy(),
            self.data.site_xmat[self._ft].reshape(3, 3).copy(),
        )
