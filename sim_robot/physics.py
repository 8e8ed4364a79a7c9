"""GhostSim: the MuJoCo world of one scenario, stepped by joint targets.

No networking here: the robot process (node.py) owns rates and Zenoh; this module
owns physics, the wrist sensor (ft_sensor.py) and ground truth. Physics only:
grasping, pressing and pivoting come from contacts and friction; object poses are set
only when a scenario is loaded, never during an episode.

Joint targets arrive once per 20 ms tick; the actuators get them ramped linearly over
the tick's ten physics steps, as a robot driver interpolates between 50 Hz setpoints.
A step target into a stiff position servo jerks the arm every tick, and the wrist
sensor felt that jerk as a +-10 N ripple in free motion.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sim_robot.ft_sensor import CUTOFF_HZ, FtNoise, FtSensor
from sim_robot.model import robot
from sim_robot.model.bottles import KINDS
from sim_robot.model.contacts import friction_pairs
from sim_robot.model.world import TIMESTEP, scene_xml
from sim_robot.scenario import Scenario

SUBSTEPS = 10  # 10 x 2 ms = one 20 ms control tick
TICK_S = SUBSTEPS * TIMESTEP
GRAVITY = 9.81
SETTLE_S = 0.4

__all__ = ["FtNoise", "GhostSim"]


def entity_of(model: mujoco.MjModel, geom: int) -> str:
    """A contact's party: bottle_i, table, floor, finger_left/right, robot."""
    body = model.geom_bodyid[geom]
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or ""
    if name.startswith("bottle_") or name in ("finger_left", "finger_right", "table"):
        return name
    if body == 0:
        return "floor"
    return "robot"


class GhostSim:
    def __init__(
        self,
        scenario: Scenario,
        noise: FtNoise | None = None,
        noise_seed: int = 0,
        interpolate: bool = True,
        ft_cutoff_hz: float | None = CUTOFF_HZ,
    ):
        self.noise = noise or FtNoise()
        self.interpolate = interpolate
        self.ft_cutoff_hz = ft_cutoff_hz
        self.load(scenario, noise_seed)

    # ------------------------------------------------------------------ loading
    def load(self, scenario: Scenario, noise_seed: int | None = None) -> None:
        self.scenario = scenario
        self.xml = world_xml(scenario)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qadr = np.array([m.jnt_qposadr[m.joint(j.name).id] for j in robot.JOINTS])
        self.vadr = np.array([m.jnt_dofadr[m.joint(j.name).id] for j in robot.JOINTS])
        self.act = np.array([m.actuator(f"act_{j.name}").id for j in robot.JOINTS])
        self.ft_site = m.site(robot.FT_SITE).id
        self.tool_site = m.site(robot.TOOL_SITE).id
        self.gripper = m.body(robot.GRIPPER_BODY).id
        self.bottle_ids = [m.body(b.name).id for b in scenario.bottles]
        self._entity = [entity_of(m, g) for g in range(m.ngeom)]  # each contact's parties
        self._f_adr = m.sensor_adr[m.sensor("ft_force").id]
        self._t_adr = m.sensor_adr[m.sensor("ft_torque").id]
        self.rng = np.random.default_rng(
            [scenario.seed, noise_seed if noise_seed is not None else 0]
        )
        self.sensor = FtSensor(self.rng, TIMESTEP, self.noise, self.ft_cutoff_hz)
        self.data.qpos[self.qadr] = robot.HOME
        self.data.ctrl[self.act] = robot.HOME
        mujoco.mj_forward(m, self.data)
        # Let the bottles come to rest on the table before the episode starts.
        for _ in range(int(SETTLE_S / TIMESTEP)):
            mujoco.mj_step(m, self.data)
        self.data.time = 0.0
        self.targets = robot.HOME.copy()
        self._ramp_from = self.targets.copy()
        self._ramp_step = SUBSTEPS
        # views into MjData that every physics step reads (substep runs 500 times a second)
        d = self.data
        self._f = d.sensordata[self._f_adr : self._f_adr + 3]
        self._t = d.sensordata[self._t_adr : self._t_adr + 3]
        self._rot = d.site_xmat[self.ft_site].reshape(3, 3)
        self._com = d.subtree_com[self.gripper]
        self._site_pos = d.site_xpos[self.ft_site]
        self._weight = np.array([0.0, 0.0, -m.body_subtreemass[self.gripper] * GRAVITY])
        self._ramp_delta = np.zeros_like(self.targets)
        self.sensor.start(self._wrench_true6())
        self.sensor.tare()  # a driver tares its wrist sensor, gripper empty, before a task

    @property
    def target_kind(self):
        """The lying bottle's kind as simulated (its fill as the variation set it)."""
        kind = KINDS[self.scenario.lying.kind]
        fill = self.scenario.variation.fill
        return kind if fill is None else dataclasses.replace(kind, fill=fill)

    # ------------------------------------------------------------------ stepping
    @property
    def time_ns(self) -> int:
        return int(round(self.data.time * 1e9))

    def set_targets(self, q: np.ndarray) -> None:
        """This tick's joint targets: reached by a linear ramp over the tick's steps."""
        self._ramp_from = self.data.ctrl[self.act].copy()
        self.targets = np.asarray(q, dtype=float).copy()
        self._ramp_delta = self.targets - self._ramp_from
        self._ramp_step = 0
        if not self.interpolate:
            self._ramp_step = SUBSTEPS
            self.data.ctrl[self.act] = self.targets

    def substep(self) -> None:
        if self._ramp_step < SUBSTEPS:
            self._ramp_step += 1
            a = self._ramp_step / SUBSTEPS
            self.data.ctrl[self.act] = self._ramp_from + self._ramp_delta * a
        mujoco.mj_step(self.model, self.data)
        self.sensor.step(self._wrench_true6())

    def step_tick(self) -> None:
        for _ in range(SUBSTEPS):
            self.substep()

    # ------------------------------------------------------------------ sensing
    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.data
        return (
            d.qpos[self.qadr].copy(),
            d.qvel[self.vadr].copy(),
            d.actuator_force[self.act].copy(),
        )

    def wrench_true(self) -> tuple[np.ndarray, np.ndarray]:
        """Site-frame force/torque with the gripper's own weight tared out."""
        w = self._wrench_true6()
        return w[:3], w[3:]

    def _wrench_true6(self) -> np.ndarray:
        """wrench_true as one 6-vector, from views made at load (once per physics step)."""
        rot_t = self._rot.T
        w_site = rot_t @ self._weight
        r_site = rot_t @ (self._com - self._site_pos)
        # The sensor reads what the arm exerts to hold the gripper: minus its weight.
        # (-cross(r, w) by components: np.cross costs more than the rest together.)
        r0, r1, r2 = r_site.tolist()
        w0, w1, w2 = w_site.tolist()
        out = np.empty(6)
        out[:3] = self._f + w_site
        out[3] = self._t[0] + (r1 * w2 - r2 * w1)
        out[4] = self._t[1] + (r2 * w0 - r0 * w2)
        out[5] = self._t[2] + (r0 * w1 - r1 * w0)
        return out

    def wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """What the sensor reports: filtered reading + bias drift + white noise."""
        return self.sensor.read()

    def tare(self) -> None:
        """Zero the bias, as a driver's tare command does with the gripper empty."""
        self.sensor.tare()

    # ------------------------------------------------------------------ truth
    def tool_position(self) -> np.ndarray:
        return self.data.site_xpos[self.tool_site].copy()  # by id: data.site(name) is 0.4 ms

    def bottle_pose(self, i: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Position, quaternion (w,x,y,z) and tilt (deg from vertical) of bottle i."""
        b = self.bottle_ids[i]
        pos = self.data.xpos[b].copy()
        quat = self.data.xquat[b].copy()
        axis = self.data.xmat[b].reshape(3, 3)[:, 2]
        tilt = float(np.degrees(np.arccos(np.clip(abs(axis[2]), -1.0, 1.0))))
        if axis[2] < 0:  # upside down counts as tilted past 90
            tilt = 180.0 - tilt
        return pos, quat, tilt

    def contacts(self) -> dict[tuple[str, str], float]:
        """Normal force summed per pair of entities (sorted names)."""
        out: dict[tuple[str, str], float] = {}
        f6 = np.zeros(6)
        m, d = self.model, self.data
        for i in range(d.ncon):
            c = d.contact[i]
            a, b = self._entity[c.geom1], self._entity[c.geom2]
            if a == b:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            key = (a, b) if a < b else (b, a)
            out[key] = out.get(key, 0.0) + abs(float(f6[0]))
        return out

    def bottle_bottom_z(self, i: int) -> float:
        """Lowest point of bottle i's body above the table plane (approximate)."""
        kind = KINDS[self.scenario.bottles[i].kind]
        pos, _, tilt = self.bottle_pose(i)
        t = np.radians(min(tilt, 180 - tilt))
        half_h, r = kind.height / 2, kind.radius
        return float(pos[2] - (half_h * np.cos(t) + r * np.sin(t)) - self.scenario.table_z)


def world_xml(scenario: Scenario) -> str:
    """The scenario's MJCF: bottles where it puts them, the table and cameras where its
    store variation moves them, the lying bottle's fill and pairwise friction."""
    v = scenario.variation
    bottles = []
    for i, b in enumerate(scenario.bottles):
        kind = KINDS[b.kind]
        if i == 0 and v.fill is not None:  # the lying bottle's fill: mass and centre of mass
            kind = dataclasses.replace(kind, fill=v.fill)
        bottles.append((b.name, kind, *b.pose(scenario.table_z)))
    light = {
        "dir": scenario.light_dir,
        "diffuse": scenario.light_diffuse,
        "ambient": scenario.light_ambient,
    }

    def xml(contact: str = "") -> str:
        return scene_xml(
            bottles,
            light,
            scenario.head_jitter,
            table_dz=v.table_dz,
            table_dx=v.table_dx,
            gripper_cam_error=v.gripper_cam_error,
            contact=contact,
        )

    if v.friction_table == 1.0 and v.friction_finger == 1.0:
        return xml()
    plain = mujoco.MjModel.from_xml_string(xml())  # what the geoms would mix to
    pairs = friction_pairs(
        plain,
        scenario.lying.name,
        {
            "table": ("table_top", v.friction_table),
            "finger_left": ("pad_left", v.friction_finger),
            "finger_right": ("pad_right", v.friction_finger),
        },
    )
    return xml(pairs)
