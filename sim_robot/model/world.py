"""The fallen-bottle world: floor, table with a usable front edge, lights; composes a scene.

Geometry (metres, world frame): the robot's carriage stands at x=0 and slides along
y; the table top is at z=TABLE_Z and spans x in [TABLE_EDGE_X, TABLE_FAR_X], so its
front edge (x=TABLE_EDGE_X) faces the robot with free space below it for pressing.
Those are the nominal figures; a scenario's store variation moves the table (height
and edge) while the robot stays where it is, and may add contact pairs (`contact`).
"""

from __future__ import annotations

from schemas import N_JOINTS
from sim_robot.model import robot
from sim_robot.model.bottles import bottle_xml

TABLE_Z = 0.75
TABLE_EDGE_X = 0.30
TABLE_FAR_X = 0.95
TABLE_HALF_Y = 0.6
TIMESTEP = 0.002


def scene_xml(
    bottles: list[tuple[str, object, tuple, tuple]],
    light: dict | None = None,
    head_jitter=(0.0,) * 6,
    table_dz: float = 0.0,
    table_dx: float = 0.0,
    gripper_cam_error=(0.0,) * 6,
    contact: str = "",
) -> str:
    """Full MJCF: `bottles` are (name, BottleKind, pos, quat); `contact` goes in <contact>."""
    light = light or {"dir": (0.3, 0.2, -1.0), "diffuse": 0.7, "ambient": 0.35}
    lx, ly, lz = light["dir"]
    d, a = light["diffuse"], light["ambient"]
    cx = (TABLE_EDGE_X + TABLE_FAR_X) / 2 + table_dx
    hx = (TABLE_FAR_X - TABLE_EDGE_X) / 2
    top = TABLE_Z + table_dz
    bodies = "\n".join(bottle_xml(n, k, p, q) for n, k, p, q in bottles)
    contact_block = f"\n  <contact>\n    {contact}\n  </contact>" if contact else ""
    return f"""
<mujoco model="ghost_pnr">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic"
          noslip_iterations="5" impratio="1"/>
  <visual>
    <global offwidth="1280" offheight="480"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="{a} {a} {a}" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="floor" rgba=".52 .53 .55 1"/>
    <material name="table" rgba=".62 .5 .38 1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" dir="{lx} {ly} {lz}"
           diffuse="{d} {d} {d}" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor"
          contype="2" conaffinity="9"/>
    <body name="table" pos="{cx} 0 0">
      <geom name="table_top" type="box" size="{hx} {TABLE_HALF_Y} 0.02"
            pos="0 0 {top - 0.02}" material="table" contype="2" conaffinity="29"
            friction="0.8 0.005 0.0001" condim="4"/>
      <geom type="box" size="0.03 0.03 {(top - 0.04) / 2}"
            pos="{hx - 0.2} {TABLE_HALF_Y - 0.05} {(top - 0.04) / 2}" material="table"
            contype="2" conaffinity="8"/>
      <geom type="box" size="0.03 0.03 {(top - 0.04) / 2}"
            pos="{hx - 0.2} {-TABLE_HALF_Y + 0.05} {(top - 0.04) / 2}" material="table"
            contype="2" conaffinity="8"/>
    </body>
    {robot.robot_xml(0.0, TABLE_Z, head_jitter, gripper_cam_error)}
    {bodies}
  </worldbody>{contact_block}
  {robot.actuators_and_sensors_xml()}
</mujoco>
"""


assert N_JOINTS == len(robot.JOINTS)
