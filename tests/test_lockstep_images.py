"""Lockstep "wanted" images: fewer renders, and exactly the images a policy would see.

Two lockstep robots (RobotNode, driven tick by tick from here, so both start from the
same state) with cameras run the same scenario and the same commands; one
renders every camera sample (`all`, what recordings and the converter get), the other
only the samples its owner says it will read (`wanted`, what evaluation uses). On
every tick the owner wanted images for, the latest image of each stream must be the
same sample, stamp and JPEG bytes in both, and decode to the converter's frame.
"""

from __future__ import annotations

import time

import numpy as np

import schemas as s
from recorder.convert import _decode
from schemas import keys
from services.fabric import TypedSubscriber, ZenohSettings
from services.observation import decode_image

STREAMS = {"gripper": keys.camera_gripper, "head": keys.camera_head}
WANT_EVERY = 10  # as the policy server's replan interval: images read every 10th tick


def drive(node, ticks: int) -> tuple[np.ndarray, list[int]]:
    """Claim and answer `ticks` ticks of a lockstep RobotNode, tick by tick, each
    answer sent before the tick opens (so no tick waits or idles): (joints, the stamps
    of the ticks whose images the owner wanted)."""
    claim = s.ControlRequest(action="claim", client_id="tester", source="policy")
    assert node._on_control(claim).ok
    joints, wanted = [], []
    for step in range(ticks):
        q = node.sim.joint_state()[0]
        if step % WANT_EVERY == 0:
            wanted.append(node.sim.time_ns)
        target = q.copy()
        target[1] = 0.3 * np.sin(step / 10)  # the arm moves: every frame differs
        joints.append(q)
        node._on_command(
            s.JointCommand(
                position=list(map(float, target)),
                source="policy",
                sender="tester",
                tick=node.tick,
                images_wanted=(step + 1) % WANT_EVERY == 0,
            ),
            "",
        )
        node._tick_once()
    for cam in node.cameras.values():
        cam.wait()
    return np.array(joints), wanted


def latest(frames: dict[int, bytes], t: int) -> tuple[int, bytes]:
    stamp = max(k for k in frames if k <= t)
    return stamp, frames[stamp]


def test_wanted_images_are_the_images_every_frame_rendering_gives(router, session):
    from sim_robot.node import RobotNode
    from sim_robot.settings import SimRobotSettings

    nodes, subs = {}, {}
    try:
        for rid, mode in (("ghost-01", "all"), ("ghost-02", "wanted")):
            subs[rid] = {
                name: TypedSubscriber(
                    session, key(rid), s.CompressedImage, handler="queue", capacity=10_000
                )
                for name, key in STREAMS.items()
            }
            nodes[mode] = RobotNode(
                SimRobotSettings(
                    robot_id=rid,
                    clock="lockstep",
                    scenario_seed=3,
                    lockstep_images=mode,
                    zenoh=ZenohSettings(connect=[router]),
                )
            )
            nodes[mode].t0 = time.monotonic()
            nodes[mode].epoch_ns = time.time_ns()
        (j_all, wanted), (j_want, wanted2) = (drive(nodes[m], 41) for m in ("all", "wanted"))
        time.sleep(1.0)  # the last images on their way
        img = {
            rid: {
                name: {m.stamp_ns: m.data for m, _ in iter(lambda sub=sub: sub.recv(0.2), None)}
                for name, sub in streams.items()
            }
            for rid, streams in subs.items()
        }
        img_all, img_want = img["ghost-01"], img["ghost-02"]
        assert np.array_equal(j_all, j_want)  # the same motion, tick for tick
        assert wanted == wanted2 and len(wanted) == 5
        assert np.ptp(j_all[:, 1]) > 0.3
        for name in STREAMS:
            for t in wanted[1:]:  # at tick 0 nothing was sampled yet
                stamp_a, jpeg_a = latest(img_all[name], t)
                stamp_w, jpeg_w = latest(img_want[name], t)
                assert stamp_w == stamp_a, (name, t)  # the sample a policy reads at t
                assert jpeg_w == jpeg_a, (name, t)
                assert np.array_equal(decode_image(jpeg_w, (96, 128)), _decode(jpeg_a, (96, 128)))
        # 41 ticks of 20 ms: 25 gripper and 9 head samples; wanted renders those read at
        # ticks 10, 20, 30 and 40, one per stream each
        assert len(img_all["gripper"]) >= 24 and len(img_all["head"]) >= 8
        assert len(img_want["gripper"]) == 4
        assert len(img_want["head"]) == 4
    finally:
        for node in nodes.values():
            node.close()
        for streams in subs.values():
            for sub in streams.values():
                sub.close()
