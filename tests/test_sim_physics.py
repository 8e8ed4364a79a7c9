"""The simulated world in-process: catalog, scenarios, wrench physics, PnR, judge, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from schemas import Contact, ObjectPose, SimTruth
from sim_robot.judge import StageJudge
from sim_robot.model.bottles import CATALOG, KINDS, TRAINED_KINDS, UNTRAINED_KINDS
from sim_robot.model.robot import HOME, LOWER, UPPER
from sim_robot.physics import GhostSim
from sim_robot.safety import CommandGate, rate_limit
from sim_robot.scenario import TRAINED_YAW, Placement, Scenario, generate
from sim_robot.truth import truth_of
from tests.pnr_script import PnrScript


def lying_scenario(kind: str = "water_500", yaw: float = 0.3) -> Scenario:
    return Scenario(
        seed=11,
        split="trained",
        bottles=(
            Placement("bottle_0", kind, True, 0.52, 0.0, yaw),
            Placement("bottle_1", "cola_500", False, 0.80, -0.30, 0.0),
            Placement("bottle_2", "can_350", False, 0.82, 0.30, 0.0),
            Placement("bottle_3", "milk_tea_500", False, 0.86, 0.0, 0.0),
        ),
    )


def test_catalog_has_twelve_kinds_of_every_shape_and_a_held_out_split():
    assert len(CATALOG) >= 12
    assert {k.shape for k in CATALOG} == {"round", "square", "can"}
    assert set(TRAINED_KINDS).isdisjoint(UNTRAINED_KINDS)
    assert {KINDS[k].shape for k in UNTRAINED_KINDS} == {"round", "square", "can"}
    assert len({k.friction for k in CATALOG}) > 4 and len({k.total_mass for k in CATALOG}) > 8


def test_scenarios_are_reproducible_and_split():
    a, b = generate(5), generate(5)
    assert a == b
    assert generate(6) != a
    for seed in range(30):
        t, u = generate(seed, "trained"), generate(seed, "untrained")
        assert t.lying.kind in TRAINED_KINDS and u.lying.kind in UNTRAINED_KINDS
        assert abs(t.lying.yaw) <= TRAINED_YAW < abs(u.lying.yaw)
        assert len(t.bottles) == 4 and sum(p.lying for p in t.bottles) == 1
    with pytest.raises(ValueError, match="unknown bottle kinds"):
        generate(1, kinds=["beer_keg"])


def test_bottles_rest_on_the_table_after_loading():
    sim = GhostSim(generate(3))
    _, _, tilt0 = sim.bottle_pose(0)
    assert tilt0 == pytest.approx(90.0, abs=3.0)
    for i in (1, 2, 3):
        assert sim.bottle_pose(i)[2] < 2.0
        assert abs(sim.bottle_bottom_z(i)) < 0.005


def test_wrench_is_tared_and_noisy():
    sim = GhostSim(lying_scenario())
    sim.tare()
    samples = []
    for _ in range(200):
        sim.step_tick()
        samples.append(np.concatenate(sim.wrench()))
    s = np.array(samples)
    assert np.all(np.abs(s.mean(axis=0)[:3]) < 0.3)  # tared: no gripper weight
    assert 0.03 < s[:, 0].std() < 0.3  # white noise is there (MuJoCo adds none)


def test_the_tared_wrench_is_the_gravity_formula_after_a_reload():
    """wrench_true reads views of MjData made at load (it runs every physics step): the
    same numbers as the formula read afresh, also after load() made a new MjData."""
    sim = GhostSim(lying_scenario("water_500"))
    sim.load(lying_scenario("can_350"))
    script = PnrScript(sim)
    script.pick()
    d, m = sim.data, sim.model
    rot = d.site_xmat[sim.ft_site].reshape(3, 3)
    w_site = rot.T @ np.array([0.0, 0.0, -m.body_subtreemass[sim.gripper] * 9.81])
    r_site = rot.T @ (d.subtree_com[sim.gripper] - d.site_xpos[sim.ft_site])
    f_adr, t_adr = m.sensor_adr[m.sensor("ft_force").id], m.sensor_adr[m.sensor("ft_torque").id]
    force, torque = sim.wrench_true()
    np.testing.assert_array_equal(force, d.sensordata[f_adr : f_adr + 3] + w_site)
    np.testing.assert_array_equal(
        torque, d.sensordata[t_adr : t_adr + 3] + np.cross(r_site, w_site)
    )
    assert np.linalg.norm(force) > 2.0  # it holds the can


def test_holding_a_bottle_adds_its_weight_and_the_press_shows_a_transient():
    sim = GhostSim(lying_scenario("water_500"))
    log: list[np.ndarray] = []
    script = PnrScript(sim, on_tick=lambda: log.append(np.concatenate(sim.wrench())))
    script.hold(0.2)
    sim.tare()
    empty = np.array([np.concatenate(sim.wrench()) for _ in range(1)])[0]
    script.pick()
    held = np.mean(log[-10:], axis=0)
    mass = KINDS["water_500"].total_mass
    added = np.linalg.norm(held[:3] - empty[:3])
    assert added == pytest.approx(mass * 9.81, rel=0.15), added
    noise_floor = np.std(np.array(log[-10:])[:, 0])
    n_before = len(log)
    script.press()
    press = np.array(log[n_before:])
    transient = np.max(np.abs(press[:, 0] - held[0]))  # force x, the paper's channel
    assert transient > 5.0 and transient > 20 * max(noise_floor, 0.05)
    assert np.max(np.abs(press[:, 4])) > 1.0  # torque y
    assert sim.bottle_pose(0)[2] < 15.0  # turned upright in the grasp


@pytest.mark.parametrize("kind", ["water_500", "milk_tea_500", "can_350"])
def test_scripted_pnr_is_judged_a_success(kind):
    sim = GhostSim(lying_scenario(kind, yaw=-0.4))
    judge = StageJudge()
    ticks = [0]

    def on_tick():
        ticks[0] += 1
        if ticks[0] % 5 == 0:  # the 10 Hz truth stream
            judge.update(truth_of(sim, sim.time_ns))

    script = PnrScript(sim, on_tick=on_tick)
    script.pick()
    assert judge.result.stages["pick"] is not None
    script.press()
    assert judge.result.stages["press"] is not None, sim.bottle_pose(0)
    script.place()
    script.hold(2.5)
    r = judge.result
    assert r.success, r.as_dict()
    assert r.stages["pick"] < r.stages["press"] < r.stages["place"]
    assert r.first_touch_s <= r.first_hold_s <= r.stages["pick"]  # how a failed pick is told
    assert r.closest_m < 0.05


def _truth(t: float, tilt: float, contacts: dict, z: float = 0.9, others_tilt: float = 0.0):
    objs = [
        ObjectPose(
            name="bottle_0",
            kind="water_500",
            position=[0.5, 0, z],
            quaternion=[1, 0, 0, 0],
            tilt_deg=tilt,
        )
    ]
    objs += [
        ObjectPose(
            name=f"bottle_{i}",
            kind="cola_500",
            position=[0.8, 0, 0.84],
            quaternion=[1, 0, 0, 0],
            tilt_deg=others_tilt,
        )
        for i in (1, 2, 3)
    ]
    cs = [Contact(a=a, b=b, normal_force=f) for (a, b), f in contacts.items()]
    return SimTruth(
        stamp_ns=int(t * 1e9), objects=objs, contacts=cs, gripper_position=[0.5, 0, 1.2]
    )


def test_judge_fails_on_knocked_bottle_and_needs_the_edge_contact():
    held = {("bottle_0", "finger_left"): 30.0, ("bottle_0", "finger_right"): 30.0}
    j = StageJudge()
    j.update(_truth(0.0, 90, {("bottle_0", "table"): 5.0}, z=0.783))
    j.update(_truth(1.0, 90, held, z=0.95))
    assert j.result.stages["pick"] == 1.0
    j.update(_truth(2.0, 5.0, held, z=0.95))  # upright, but never pressed on the table
    assert j.result.stages["press"] is None
    j.update(_truth(3.0, 60, {**held, ("bottle_0", "table"): 10.0}, z=0.85))
    assert j.result.held_tilt_min_deg == 5.0  # how far it turned in the grasp, since Pick
    j.update(_truth(4.0, 5.0, held, z=0.95))
    assert j.result.stages["press"] == 4.0
    j.update(_truth(5.0, 5.0, held, others_tilt=80.0))
    assert j.result.failure and "knocked" in j.result.failure and not j.result.success


def test_command_gate():
    gate = CommandGate()
    ok = gate.check(HOME, HOME)
    assert ok.accepted and not ok.clamped
    nan = HOME.copy()
    nan[3] = np.nan
    assert not gate.check(nan, HOME).accepted
    far = HOME.copy()
    far[1] += 0.6
    v = gate.check(far, HOME)
    assert not v.accepted and "jump on arm_1" in v.reason
    over = HOME.copy()
    over[8] = 0.06
    v = gate.check(over, HOME)
    assert v.accepted and v.clamped and v.target[8] == UPPER[8]
    assert not gate.check(HOME[:9], HOME).accepted
    step = rate_limit(HOME, HOME + 1.0, 0.02)
    assert np.all(step - HOME <= 0.02 * 2.5 + 1e-9)
    assert np.all(LOWER < UPPER)


def test_same_seed_and_commands_are_bit_identical():
    def run() -> np.ndarray:
        sim = GhostSim(generate(9), noise_seed=1)
        rows = []
        for k in range(150):
            q = HOME.copy()
            q[1] = 0.3 * np.sin(k / 20)
            q[8:] = 0.045 - 0.0002 * k
            sim.set_targets(q)
            sim.step_tick()
            pos, vel, eff = sim.joint_state()
            f, t = sim.wrench()
            rows.append(np.concatenate([pos, vel, eff, f, t]))
        return np.array(rows)

    a, b = run(), run()
    assert np.array_equal(a, b)
    assert np.ptp(a[:, 1]) > 0.3  # it really moved
