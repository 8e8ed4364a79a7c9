"""The Ghost robot in MJCF: a 7-DoF arm on a prismatic rail with a two-finger gripper.

Joint order matches schemas.JOINT_NAMES: rail, arm_1..arm_7, finger_left, finger_right.
Collision bits (contype/conaffinity) are shared with world.py:
  1 bottles, 2 static world, 4 finger pads, 8 arm links, 16 finger plates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas import JOINT_NAMES

# Home pose: gripper pointing down above the table near edge, fingers open.
HOME = np.array([0.0, 0.0, -0.24, 0.0, 2.02, 0.0, 1.36, 0.0, 0.045, 0.045])
TOOL_SITE = "tool"  # between the finger pads
FT_SITE = "wrist_ft"
GRIPPER_BODY = "gripper"
FINGER_OPEN = 0.045
FINGER_RANGE = (0.0, 0.05)


@dataclass(frozen=True)
class JointSpec:
    name: str
    lower: float
    upper: float
    vmax: float  # rad/s or m/s: the safety layer rate-limits targets to this
    kp: float
    force: float  # actuator force/torque limit


JOINTS: tuple[JointSpec, ...] = (
    JointSpec("rail", -0.5, 0.5, 0.5, 8000.0, 400.0),
    JointSpec("arm_1", -2.9, 2.9, 1.5, 3000.0, 150.0),
    JointSpec("arm_2", -1.76, 1.76, 1.5, 3000.0, 150.0),
    JointSpec("arm_3", -2.9, 2.9, 1.5, 2000.0, 120.0),
    JointSpec("arm_4", -0.2, 2.9, 1.5, 2000.0, 120.0),
    JointSpec("arm_5", -2.9, 2.9, 2.0, 600.0, 40.0),
    JointSpec("arm_6", -2.9, 2.9, 2.0, 600.0, 40.0),
    JointSpec("arm_7", -2.9, 2.9, 2.5, 300.0, 20.0),
    JointSpec("finger_left", *FINGER_RANGE, 0.2, 1200.0, 40.0),
    JointSpec("finger_right", *FINGER_RANGE, 0.2, 1200.0, 40.0),
)
assert tuple(j.name for j in JOINTS) == JOINT_NAMES

LOWER = np.array([j.lower for j in JOINTS])
UPPER = np.array([j.upper for j in JOINTS])
VMAX = np.array([j.vmax for j in JOINTS])

# Head cameras in the carriage frame (carriage origin is at table height).
HEAD_POS = np.array([-0.15, 0.10, 0.95])
HEAD_LEFT_TARGET = np.array([0.55, 0.22, -0.1])
HEAD_RIGHT_TARGET = np.array([0.55, -0.22, -0.1])
HEAD_FOVY = 70


def look_xyaxes(pos: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> str:
    """MJCF xyaxes of a camera at `pos` looking at `target` (MuJoCo cameras look along -z)."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    return " ".join(f"{v:.5f}" for v in (*r, *u))


LINK = 'contype="8" conaffinity="3" group="1"'
PLATE = 'contype="16" conaffinity="2" group="1"'
PAD = (
    'contype="4" conaffinity="3" condim="4" friction="1.0 0.005 0.0001" '
    'solref="0.004 1" solimp="0.95 0.99 0.001" group="1"'
)


def _joint(name: str, kind: str, axis: str) -> str:
    j = next(j for j in JOINTS if j.name == name)
    damping = 2.0 if kind == "hinge" else 20.0
    return (
        f'<joint name="{name}" type="{kind}" axis="{axis}" range="{j.lower} {j.upper}" '
        f'damping="{damping}" armature="0.05"/>'
    )


def head_cameras_xml(jitter=(0.0,) * 6) -> str:
    """The two head cameras; `jitter` = dx, dy, dz (m), dyaw, dpitch, droll (rad)."""
    dx, dy, dz, dyaw, dpitch, droll = jitter
    up = (0.0, np.sin(droll), np.cos(droll))
    out = []
    for name, sign, target in (
        ("head_left", 1.0, HEAD_LEFT_TARGET),
        ("head_right", -1.0, HEAD_RIGHT_TARGET),
    ):
        pos = HEAD_POS * [1.0, sign, 1.0] + [dx, dy, dz]
        dist = float(np.linalg.norm(target - pos))
        tgt = target + [0.0, dist * dyaw, dist * dpitch]
        out.append(
            f'<camera name="{name}" pos="{pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f}" '
            f'xyaxes="{look_xyaxes(pos, tgt, up)}" fovy="{HEAD_FOVY}"/>'
        )
    return "\n".join(out)


def robot_xml(
    base_x: float = 0.0,
    base_z: float = 0.75,
    head_jitter=(0.0,) * 6,
    gripper_cam_error=(0.0,) * 6,
) -> str:
    """Worldbody fragment of the robot (the carriage carries the head cameras)."""
    return f"""
<body name="carriage" pos="{base_x} 0 {base_z}" gravcomp="1">
  {_joint("rail", "slide", "0 1 0")}
  <inertial pos="0 0 0" mass="20" diaginertia="1 1 1"/>
  <geom name="pedestal" type="box" size="0.1 0.1 0.05" pos="0 0 0.05" rgba=".25 .25 .3 1" {LINK}/>
  <geom name="column" type="cylinder" size="0.03 0.45" pos="-0.15 0 0.45" rgba=".3 .3 .35 1"
        contype="0" conaffinity="0" group="1"/>
  {head_cameras_xml(head_jitter)}
  <body name="link1" pos="0 0 0.1" gravcomp="1">
    {_joint("arm_1", "hinge", "0 0 1")}
    <inertial pos="0 0 0.1" mass="3" diaginertia="0.02 0.02 0.01"/>
    <geom type="cylinder" size="0.06 0.1" pos="0 0 0.1" rgba=".85 .85 .88 1" {LINK}/>
    <body name="link2" pos="0 0 0.233" gravcomp="1">
      {_joint("arm_2", "hinge", "0 1 0")}
      <inertial pos="0 0 0" mass="2.5" diaginertia="0.01 0.01 0.01"/>
      <geom type="sphere" size="0.06" rgba=".85 .85 .88 1" {LINK}/>
      <body name="link3" pos="0 0 0" gravcomp="1">
        {_joint("arm_3", "hinge", "0 0 1")}
        <inertial pos="0 0 0.16" mass="2.5" diaginertia="0.03 0.03 0.005"/>
        <geom type="capsule" fromto="0 0 0.05 0 0 0.27" size="0.045" rgba=".85 .85 .88 1" {LINK}/>
        <body name="link4" pos="0 0 0.316" gravcomp="1">
          {_joint("arm_4", "hinge", "0 1 0")}
          <inertial pos="0 0 0" mass="2" diaginertia="0.01 0.01 0.01"/>
          <geom type="sphere" size="0.05" rgba=".3 .3 .35 1" {LINK}/>
          <body name="link5" pos="0 0 0" gravcomp="1">
            {_joint("arm_5", "hinge", "0 0 1")}
            <inertial pos="0 0 0.19" mass="2" diaginertia="0.03 0.03 0.004"/>
            <geom type="capsule" fromto="0 0 0.05 0 0 0.33" size="0.04" rgba=".85 .85 .88 1"
                  {LINK}/>
            <body name="link6" pos="0 0 0.384" gravcomp="1">
              {_joint("arm_6", "hinge", "0 1 0")}
              <inertial pos="0 0 0" mass="1" diaginertia="0.003 0.003 0.003"/>
              <geom type="sphere" size="0.042" rgba=".3 .3 .35 1" {LINK}/>
              <body name="link7" pos="0 0 0" gravcomp="1">
                {_joint("arm_7", "hinge", "0 0 1")}
                <inertial pos="0 0 0.04" mass="0.6" diaginertia="0.001 0.001 0.001"/>
                <geom type="cylinder" size="0.035 0.03" pos="0 0 0.04" rgba=".85 .85 .88 1"
                      {LINK}/>
                {gripper_xml(gripper_cam_error)}
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>
"""


GRIPPER_CAM_POS = np.array([0.045, 0.0, 0.075])
GRIPPER_CAM_AXES = np.array([[0.0, 1.0, 0.0], [0.707, 0.0, 0.707]])  # camera x, y in the gripper


def gripper_camera_xml(error=(0.0,) * 6) -> str:
    """The gripper camera, tilted 45 degrees; `error` = dx dy dz (m), rx ry rz (rad) of its
    mounting and calibration, about the gripper's axes."""
    error = np.asarray(error, dtype=float)
    if not error.any():  # the nominal mounting, written as it always was
        return (
            '<camera name="gripper_cam" pos="0.045 0 0.075" xyaxes="0 1 0 0.707 0 0.707" '
            'fovy="90"/>'
        )
    rot = _rotation(error[3:])
    pos = GRIPPER_CAM_POS + error[:3]
    axes = GRIPPER_CAM_AXES @ rot.T
    xy = " ".join(f"{v:.5f}" for v in axes.reshape(6))
    return (
        f'<camera name="gripper_cam" pos="{pos[0]:.5f} {pos[1]:.5f} {pos[2]:.5f}" '
        f'xyaxes="{xy}" fovy="90"/>'
    )


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def gripper_xml(cam_error=(0.0,) * 6) -> str:
    """Gripper below the F/T sensor; fingers close along the gripper's y axis.

    Finger pads are spheres so a held bottle can pivot about the closing axis when
    pressed against the table edge (the measured recipe: ../shared/NOTES.md outside this
    repository, "Press-to-reorient is physically feasible in MuJoCo").
    """
    return f"""
<body name="{GRIPPER_BODY}" pos="0 0 0.075">
  <site name="{FT_SITE}" pos="0 0 0" size="0.01" rgba="0 0 0 0"/>
  <inertial pos="0 0 0.03" mass="0.6" diaginertia="0.002 0.002 0.001"/>
  <geom name="ft_sensor" type="cylinder" size="0.04 0.0125" pos="0 0 0.0125" rgba=".2 .2 .2 1"
        {LINK}/>
  <geom name="palm" type="box" size="0.035 0.075 0.02" pos="0 0 0.045" rgba=".2 .2 .22 1"
        {LINK}/>
  <site name="{TOOL_SITE}" pos="0 0 0.235" size="0.006" rgba="0 0 0 0"/>
  {gripper_camera_xml(cam_error)}
  <body name="finger_left" pos="0 0 0.065">
    {_joint("finger_left", "slide", "0 1 0")}
    <inertial pos="0 0.02 0.09" mass="0.08" diaginertia="2e-4 2e-4 1e-5"/>
    <geom name="plate_left" type="box" size="0.012 0.004 0.095" pos="0 0.021 0.095"
          rgba=".6 .6 .62 1" {PLATE}/>
    <geom name="pad_left" type="sphere" size="0.012" pos="0 0.017 0.17" rgba=".1 .1 .1 1"
          {PAD}/>
  </body>
  <body name="finger_right" pos="0 0 0.065">
    {_joint("finger_right", "slide", "0 -1 0")}
    <inertial pos="0 -0.02 0.09" mass="0.08" diaginertia="2e-4 2e-4 1e-5"/>
    <geom name="plate_right" type="box" size="0.012 0.004 0.095" pos="0 -0.021 0.095"
          rgba=".6 .6 .62 1" {PLATE}/>
    <geom name="pad_right" type="sphere" size="0.012" pos="0 -0.017 0.17" rgba=".1 .1 .1 1"
          {PAD}/>
  </body>
</body>
"""


def actuators_xml() -> str:
    rows = []
    for j in JOINTS:
        ctrl = f'ctrlrange="{j.lower} {j.upper}"'
        rows.append(
            f'<position name="act_{j.name}" joint="{j.name}" kp="{j.kp}" dampratio="1" '
            f'{ctrl} forcerange="{-j.force} {j.force}"/>'
        )
    return "\n".join(rows)


def sensors_xml() -> str:
    return f"""
<force name="ft_force" site="{FT_SITE}"/>
<torque name="ft_torque" site="{FT_SITE}"/>
"""


def actuators_and_sensors_xml() -> str:
    """The <actuator> and <sensor> sections every model of the robot carries."""
    return f"""<actuator>
    {actuators_xml()}
  </actuator>
  <sensor>
    {sensors_xml()}
  </sensor>"""
