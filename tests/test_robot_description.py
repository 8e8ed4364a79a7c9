"""The robot describes itself (robot/{rid}/description) and every client builds its body
from that, not from the simulator's code (issue 22); the import graph keeps it so."""

from __future__ import annotations

import ast

import mujoco
import numpy as np

import schemas as s
from schemas import keys
from services.fabric import TypedSubscriber
from services.robot_model import RobotModel, ToolIK, cached_description, fetch_description
from services.stages import RobotKinematics
from sim_robot.description import describe
from sim_robot.model import robot
from sim_robot.physics import GhostSim
from sim_robot.scenario import generate
from tests.conftest import ROOT, spawn, stop

RID = "ghost-01"
PACKAGES = ("schemas", "services", "recorder", "trainer", "sim_robot", "deploy")
# who may not import whom (docs/ARCHITECTURE.md, "Who may import whom")
FORBIDDEN = {
    "schemas": set(PACKAGES) - {"schemas"},  # the wire formats depend on nothing of ours
    "services": {"sim_robot", "trainer", "recorder", "deploy"},
    "sim_robot": {"trainer", "recorder", "deploy"},
    "recorder": {"trainer"},
}
# the one sanctioned exception: the scripted operator reads sim-side facts (judge
# thresholds, bottle kinds, where the table really is) as a human's eyes would
ALLOWED = {("services/teleop/scripted.py", "sim_robot")}


def _imports(path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_no_package_imports_what_it_may_not():
    bad = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            for target in _imports(path) & FORBIDDEN.get(pkg, set()):
                if (rel, target) not in ALLOWED:
                    bad.append(f"{rel} -> {target}")
    assert not bad, bad


def test_the_cached_description_is_what_the_sim_robot_answers():
    assert cached_description().sha256 == describe("ghost-01").sha256
    assert cached_description().verified()


def _sim_tool(sim: GhostSim, q: np.ndarray) -> np.ndarray:
    sim.data.qpos[sim.qadr] = q
    mujoco.mj_kinematics(sim.model, sim.data)
    return sim.tool_position()


def test_fk_from_the_fetched_description_puts_the_tool_where_the_sim_does(router, session):
    proc = spawn("-m", "sim_robot", "--connect", router, "--clock", "lockstep",
                 "--no-cameras", "--scenario", "3", ready="ready", timeout=90)  # fmt: skip
    truth = TypedSubscriber(session, keys.sim_truth(RID), s.SimTruth, handler="latest")
    joints = TypedSubscriber(session, keys.joints(RID), s.JointState, handler="latest")
    try:
        desc = fetch_description(session, RID, timeout=20)
        assert desc.robot_id == RID and desc.verified()
        assert [j.name for j in desc.joints] == list(s.JOINT_NAMES)
        assert "table" not in desc.mjcf and "bottle" not in desc.mjcf  # the robot alone
        assert {c.frame for c in desc.cameras} == {"gripper_cam", "head_left", "head_right"}
        model = RobotModel(desc)
        # live: the tool where the robot's own truth says, at the joints it reports
        st, js = truth.recv(timeout=10), joints.recv(timeout=10)
        assert st is not None and js is not None
        tool, _, _ = model.forward(np.array(js[0].position))
        assert np.linalg.norm(tool - np.array(st[0].gripper_position)) < 1e-3
    finally:
        stop(proc)
    # random joint vectors within the limits, against the simulator's whole world
    sim = GhostSim(generate(3))
    rng = np.random.default_rng(0)
    kin, ik = RobotKinematics(model), ToolIK(model)
    for _ in range(50):
        q = rng.uniform(model.lower, model.upper)
        want = _sim_tool(sim, q)
        assert np.linalg.norm(kin.update(q)[0] - want) < 1e-3
        assert np.linalg.norm(ik.tool_pose(q)[0] - want) < 1e-3


def test_a_moved_table_leaves_the_detectors_kinematics_unchanged():
    nominal = generate(0, variation="none")
    moved = generate(0)  # store variation: this seed's table is 14 mm higher
    a, b = GhostSim(nominal), GhostSim(moved)
    mujoco.mj_forward(a.model, a.data)
    mujoco.mj_forward(b.model, b.data)
    top = {k: k.data.geom("table_top").xpos[2] for k in (a, b)}
    assert abs(top[a] - top[b]) > 0.01, "seed 0 should move the table"
    kin = RobotKinematics()  # built from the description, which has no table in it
    q = robot.HOME
    before = kin.update(q)
    assert describe(RID).sha256 == cached_description().sha256  # the same robot either way
    after = kin.update(q)
    np.testing.assert_array_equal(before[0], after[0])
    # and it is the robot's tool in both worlds: the table moved, the robot did not
    np.testing.assert_allclose(_sim_tool(a, q), before[0], atol=1e-9)
    np.testing.assert_allclose(_sim_tool(b, q), before[0], atol=1e-9)
