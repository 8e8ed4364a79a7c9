"""SimTruth snapshots of a GhostSim (object poses, contacts): for evaluation only."""

from __future__ import annotations

import numpy as np

from schemas import Contact, ObjectPose, SimTruth
from sim_robot.physics import GhostSim


def truth_of(sim: GhostSim, stamp_ns: int, tick: int | None = None) -> SimTruth:
    objects = []
    for i, b in enumerate(sim.scenario.bottles):
        pos, quat, tilt = sim.bottle_pose(i)
        objects.append(
            ObjectPose(
                name=b.name,
                kind=b.kind,
                position=pos.tolist(),
                quaternion=quat.tolist(),
                tilt_deg=float(np.clip(tilt, 0.0, 180.0)),
            )
        )
    contacts = [Contact(a=a, b=b, normal_force=f) for (a, b), f in sim.contacts().items()]
    return SimTruth(
        stamp_ns=stamp_ns,
        objects=objects,
        contacts=contacts,
        gripper_position=sim.tool_position().tolist(),
        tick=tick,
    )
