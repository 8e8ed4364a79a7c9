"""What the simulated Ghost answers on robot/{rid}/description: its own body, as a real
robot's driver would state it (MJCF of the robot alone, limits, frames, cameras as
calibrated). Nominal mounting: a per-episode calibration error (the store variation)
is what the cameras really do, not what the robot believes."""

from __future__ import annotations

import math

import mujoco

from schemas import JOINT_NAMES, RobotDescription
from schemas.description import CameraDescription, JointDescription
from sim_robot.model import robot
from sim_robot.model.world import TIMESTEP
from sim_robot.render import HEIGHT, STREAMS, WIDTH

BASE_Z = 0.75  # the carriage's mounting height in the store frame (the robot's own fact)


def robot_mjcf() -> str:
    """The robot alone, at its mounting pose: no table, no floor, no bottles."""
    return f"""<mujoco model="ghost">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}"/>
  <worldbody>
    {robot.robot_xml(0.0, BASE_Z)}
  </worldbody>
  {robot.actuators_and_sensors_xml()}
</mujoco>
"""


def _cameras(model: mujoco.MjModel) -> list[CameraDescription]:
    out = []
    for stream, frames in STREAMS.items():
        for frame in frames:
            cam = model.camera(frame)
            f = HEIGHT / 2 / math.tan(math.radians(float(cam.fovy[0])) / 2)
            out.append(
                CameraDescription(
                    stream=stream,
                    frame=frame,
                    parent=model.body(int(cam.bodyid[0])).name,
                    pos=[float(v) for v in cam.pos],
                    quat=[float(v) for v in cam.quat],
                    width=WIDTH,
                    height=HEIGHT,
                    fx=f,
                    fy=f,
                    cx=WIDTH / 2,
                    cy=HEIGHT / 2,
                )
            )
    return out


def describe(robot_id: str) -> RobotDescription:
    mjcf = robot_mjcf()
    model = mujoco.MjModel.from_xml_string(mjcf)
    fields = {
        "robot_id": robot_id,
        "mjcf": mjcf,
        "joints": [
            JointDescription(name=j.name, lower=j.lower, upper=j.upper, velocity=j.vmax)
            for j in robot.JOINTS
        ],
        "home": [float(v) for v in robot.HOME],
        "tool_frame": robot.TOOL_SITE,
        "ft_frame": robot.FT_SITE,
        "finger_joints": list(JOINT_NAMES[8:]),
        "finger_open": robot.FINGER_OPEN,
        "cameras": _cameras(model),
    }
    draft = RobotDescription(**fields, sha256="0" * 64)
    return draft.model_copy(update={"sha256": draft.digest(draft.model_dump(mode="json"))})
