"""SimTruth snapshots of a GhostSim (object poses, contacts, the scene as it really
is): for evaluation only."""

from __future__ import annotations

import numpy as np

from schemas import Contact, ObjectPose, SceneTruth, SimTruth
from sim_robot.model.world import TABLE_EDGE_X
from sim_robot.physics import GhostSim


def scene_of(sim: GhostSim) -> SceneTruth:
    sc = sim.scenario
    v = sc.variation
    target = sim.bottle_ids[0]
    return SceneTruth(
        variation=v.mode,
        table_z=sc.table_z,
        table_edge_x=TABLE_EDGE_X + v.table_dx,
        target_fill=float(sim.target_kind.fill),
        target_mass_kg=float(sim.model.body_mass[target]),
        friction_table=v.friction_table,
        friction_finger=v.friction_finger,
        gripper_cam_error=list(v.gripper_cam_error),
        head_cam_error=list(sc.head_jitter),
    )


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
        scene=scene_of(sim),
    )
