"""recorder foxglove: the 3D panel's inputs (link frames, shapes, description) added to
an episode; the frames compose to the sim's own tool position."""

from __future__ import annotations

import json

import numpy as np
from mcap.reader import make_reader

import schemas as s
from recorder.scene3d import TOOL, WORLD, RobotFrames, add_3d, plot_3d
from sim_robot.model.robot import HOME
from tests.foxglove_walk import walk
from tests.synthetic_episode import write_episode


def _compose(tf: s.FrameTransforms, child: str) -> np.ndarray:
    """The child frame's origin in the world, walking parent links up."""
    import mujoco

    by_child = {t.child_frame_id: t for t in tf.transforms}
    pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
    while child != WORLD:
        t = by_child[child]
        p = np.array([t.translation.x, t.translation.y, t.translation.z])
        q = np.array([t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z])
        new_pos, new_quat = np.zeros(3), np.zeros(4)
        mujoco.mju_mulPose(new_pos, new_quat, p, q, pos, quat)
        pos, quat, child = new_pos, new_quat, t.parent_frame_id
    return pos


def test_the_link_frames_compose_to_the_sims_tool_position():
    """Frames from the robot's description, checked against the simulator's own world."""
    import mujoco

    from sim_robot.physics import GhostSim
    from sim_robot.scenario import generate

    frames = RobotFrames()
    sim = GhostSim(generate(0, "trained"))
    rng = np.random.default_rng(0)
    for k in range(20):
        q = HOME + (rng.uniform(-0.4, 0.4, 10) if k else 0) * np.r_[np.ones(8), 0, 0]
        tf = frames.transforms(q, 10**18)
        sim.data.qpos[sim.qadr] = q
        mujoco.mj_kinematics(sim.model, sim.data)
        assert np.linalg.norm(_compose(tf, TOOL) - sim.tool_position()) < 1e-3


def test_an_episode_gets_tf_scene_and_description(tmp_path):
    from services.robot_model import cached_description

    attached = s.encode(cached_description())  # as the recorder attaches the robot's
    src = write_episode(tmp_path / "ep.mcap", seconds=1.0, description=attached)
    counts = add_3d(src, tmp_path / "ep.3d.mcap")
    with open(src, "rb") as f:
        before = make_reader(f).get_summary().statistics.channel_message_counts
    with open(tmp_path / "ep.3d.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: cid for cid, c in summary.channels.items()}
        after = summary.statistics.channel_message_counts
        for sch in summary.schemas.values():
            walk(json.loads(sch.data), sch.name)  # Foxglove takes every schema
        attachments = list(reader.iter_attachments())
        scene = [s.decode(s.SceneUpdate, m.data) for _, _, m in reader.iter_messages(
            topics=["/scene"])]  # fmt: skip
    joints = next(v for cid, v in before.items() if summary.channels[cid].topic.endswith("joints"))
    assert after[topics["/tf"]] == counts["tf"] == joints
    assert sum(after.values()) == sum(before.values()) + counts["tf"] + counts["scene"]
    by_name = {a.name: a.data for a in attachments}
    assert b"<mujoco" in by_name["robot_description.xml"]
    assert by_name["robot_description.json"] == attached  # the recorded one, copied
    shapes = [e for u in scene for e in u.entities if e.id.startswith("robot/")]
    assert len(shapes) >= 8 and all(e.frame_locked for e in shapes)  # every link, drawn
    assert {e.frame_id for e in shapes} <= {t.child_frame_id for t in RobotFrames().transforms(
        HOME, 0).transforms}  # fmt: skip
    plot_3d(tmp_path / "ep.3d.mcap", tmp_path / "scene.png")  # drawn from /tf and /scene
    assert (tmp_path / "scene.png").stat().st_size > 10_000


def test_a_tampered_description_is_refused_and_nothing_is_written(tmp_path):
    import pytest

    from recorder.align import EpisodeError
    from services.robot_model import cached_description

    desc = cached_description()
    tampered = desc.model_copy(update={"finger_open": desc.finger_open + 0.01})  # same hash
    src = write_episode(tmp_path / "ep.mcap", seconds=0.5, description=s.encode(tampered))
    with pytest.raises(EpisodeError, match="sha256"):
        add_3d(src, tmp_path / "ep.3d.mcap")
    assert not (tmp_path / "ep.3d.mcap").exists()  # and a fixed run may write it later
