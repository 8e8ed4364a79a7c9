"""Store variation in the world model, and the wrist F/T sensor model (in-process)."""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np
import pytest

from sim_robot.ft_sensor import Butterworth2
from sim_robot.model.bottles import KINDS
from sim_robot.model.contacts import friction_pairs
from sim_robot.model.world import TABLE_EDGE_X, TABLE_Z, scene_xml
from sim_robot.physics import GhostSim, world_xml
from sim_robot.scenario import Placement, Scenario, generate
from sim_robot.truth import truth_of
from sim_robot.variation import RANGES, SceneVariation, draw
from tests.pnr_script import PnrScript
from tests.test_sim_physics import lying_scenario

# sha256 (first 16 hex) of the scene MJCF before store variation existed (git a1a1943):
# `variation="none"` must give exactly these worlds, so older data stays comparable.
NOMINAL = {
    ("trained", 0): "eaa8c1c87cd12a63",
    ("trained", 7): "91775b3628903ede",
    ("untrained", 1): "5f57480ef2d964ad",
    ("untrained", 123): "cd984bb091f05f1b",
}


@pytest.mark.parametrize(("split", "seed"), list(NOMINAL))
def test_variation_none_is_the_nominal_scene_exactly(split, seed):
    xml = world_xml(generate(seed, split, variation="none"))
    assert hashlib.sha256(xml.encode()).hexdigest()[:16] == NOMINAL[(split, seed)]


def test_variation_comes_from_the_seed_within_documented_ranges():
    assert draw(3, "trained") == draw(3, "trained") != draw(4, "trained")
    assert generate(3).bottles == generate(3, variation="none").bottles  # same scene under it
    for split, far in (("trained", False), ("untrained", True)):
        vs = [draw(s, split) for s in range(300)]
        r = RANGES[split]
        dz = np.array([v.table_dz for v in vs])
        assert np.all(np.abs(dz) <= r.table_dz_m) and np.all(
            np.abs([v.table_dx for v in vs]) <= r.table_dx_m
        )
        assert np.all([r.fill[0] <= v.fill <= 1.0 for v in vs])
        assert np.all([r.friction_scale[0] <= v.friction_table <= r.friction_scale[1] for v in vs])
        # untrained reaches beyond the trained range
        beyond = np.abs(dz) > RANGES["trained"].table_dz_m
        assert beyond.any() == far
    with pytest.raises(ValueError, match="variation must be"):
        draw(1, "trained", "wild")


def test_the_table_moves_and_the_robot_does_not():
    sc = generate(0)
    v = sc.variation
    assert v.mode == "store" and abs(v.table_dz) > 1e-4
    sim = GhostSim(sc)
    top = sim.model.geom("table_top")
    assert sim.data.geom_xpos[top.id][2] + top.size[2] == pytest.approx(TABLE_Z + v.table_dz)
    edge = sim.data.geom_xpos[top.id][0] - top.size[0]
    assert edge == pytest.approx(TABLE_EDGE_X + v.table_dx)
    nominal = GhostSim(generate(0, variation="none"))
    assert sim.tool_position() == pytest.approx(nominal.tool_position(), abs=1e-9)
    assert abs(sim.bottle_bottom_z(0)) < 0.005  # the bottle lies on the moved table
    scene = truth_of(sim, 0).scene
    assert scene.table_z == pytest.approx(TABLE_Z + v.table_dz) and scene.variation == "store"
    assert truth_of(nominal, 0).scene.variation == "none"


def test_fill_sets_the_mass_and_lowers_the_centre_of_mass():
    def target(fill):
        sc = lying_scenario("water_500")
        sc = Scenario(sc.seed, sc.split, sc.bottles, variation=SceneVariation("store", fill=fill))
        sim = GhostSim(sc)
        b = sim.model.body("bottle_0")
        return sim.model.body_mass[b.id], sim.model.body_ipos[b.id][2]

    (m_full, com_full), (m_low, com_low) = target(1.0), target(0.3)
    k = KINDS["water_500"]
    assert m_full == pytest.approx(k.total_mass, rel=1e-3)
    assert m_low == pytest.approx(0.04 + (k.mass - 0.04) * 0.3, rel=1e-3)
    assert com_low < com_full  # the liquid sits at the bottom


def test_gripper_camera_error_moves_only_the_rendered_camera():
    sc = generate(2)
    sim, nominal = GhostSim(sc), GhostSim(generate(2, variation="none"))
    cam = sim.model.camera("gripper_cam").id
    moved = np.linalg.norm(sim.model.cam_pos[cam] - nominal.model.cam_pos[cam])
    assert 1e-4 < moved < 0.03
    assert not np.allclose(sim.model.cam_quat[cam], nominal.model.cam_quat[cam])
    assert sim.model.nbody == nominal.model.nbody  # nothing physical added


def _pushed_bottle(contact_scale: float | None) -> np.ndarray:
    """A lying bottle pushed along its axis (3.5 N, under what full friction holds, over
    what half of it does), 1.2 s: where it ends up."""
    bottles = [
        (
            "bottle_0",
            KINDS["cola_500"],
            *Placement("bottle_0", "cola_500", True, 0.6, 0.0, 0.0).pose(),
        )
    ]
    xml = scene_xml(bottles)
    if contact_scale is not None:
        plain = mujoco.MjModel.from_xml_string(xml)
        xml = scene_xml(
            bottles,
            contact=friction_pairs(
                plain,
                "bottle_0",
                {"table": ("table_top", contact_scale), "finger_left": ("pad_left", 1.0)},
            ),
        )
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    b = m.body("bottle_0").id
    for k in range(600):
        d.xfrc_applied[b, 0] = 3.5 * min(1.0, k / 200)
        mujoco.mj_step(m, d)
    return d.xpos[b].copy()


def test_friction_pairs_mix_like_the_geoms_and_scale_only_sliding():
    dynamic = _pushed_bottle(None)
    same = _pushed_bottle(1.0)
    assert same == pytest.approx(dynamic, abs=2e-4)  # the pair reproduces the mixed contact
    slippery, grippy = _pushed_bottle(0.5), _pushed_bottle(1.5)
    assert abs(dynamic[0] - 0.6) < 0.005 and abs(dynamic[2] - same[2]) < 1e-4  # it held
    assert slippery[0] - 0.6 > 0.05  # half the friction: it slides along its axis
    assert abs(grippy[0] - 0.6) < 0.005


def test_butterworth_passes_dc_and_cuts_what_would_alias():
    f = Butterworth2(15.0, 500.0, 1)
    f.reset(np.zeros(1))
    t = np.arange(0, 2, 1 / 500)

    def gain(hz):
        f.reset(np.zeros(1))
        y = np.array([f(np.array([np.sin(2 * np.pi * hz * ti)]))[0] for ti in t])
        return np.ptp(y[500:]) / 2

    f.reset(np.zeros(1))
    dc = [f(np.array([1.0]))[0] for _ in range(300)]
    assert dc[-1] == pytest.approx(1.0, abs=1e-6)
    assert gain(2.0) > 0.98
    assert gain(15.0) == pytest.approx(1 / np.sqrt(2), abs=0.03)  # -3 dB at the cutoff
    assert gain(50.0) < 0.1 and gain(100.0) < 0.03  # what 40 Hz sampling would fold in


def _free_motion_force(interpolate: bool, cutoff: float | None) -> float:
    sim = GhostSim(lying_scenario(), interpolate=interpolate, ft_cutoff_hz=cutoff)
    sim.tare()
    forces = []
    script = PnrScript(sim, on_tick=lambda: forces.append(np.linalg.norm(sim.wrench()[0])))
    p, _ = script.ik.tool_pose(script.q)
    script.move(p + [0.08, 0.10, -0.05], 0.4, 1.0)  # a brisk free move, nothing touched
    script.move(p, 0.0, 1.0)
    return float(np.sqrt(np.mean(np.square(forces))))


def test_free_motion_wrench_is_quiet_once_targets_are_ramped_and_filtered():
    raw = _free_motion_force(interpolate=False, cutoff=None)
    smooth = _free_motion_force(interpolate=True, cutoff=15.0)
    assert raw > 2.0  # step targets jerk the arm every tick; the sensor felt it
    assert smooth < 1.0, smooth
