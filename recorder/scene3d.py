"""What Foxglove's 3D panel needs, added to a recorded episode: the robot's link frames
(foxglove.FrameTransforms on /tf, one per recorded JointState, from forward kinematics
of the robot's MJCF), the robot's shapes, the table and the bottles (foxglove.SceneUpdate
on /scene: shapes locked to their link frames once, bottles at every SimTruth), and the
robot description (MJCF) as an attachment.

    python -m recorder foxglove EPISODE.mcap [--out EPISODE.3d.mcap]

A copy, not an edit: the recorded file stays as it was. The robot's body is the
description the recorder attached to the episode (the cached one for older files); the
table and bottles are the sim's truth, drawn with the sim's table and bottle sizes.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

import schemas as s
from recorder.align import recorded_description
from recorder.mcap_io import McapFile
from schemas import scene3d as f3
from services.robot_model import cached_description
from sim_robot.model.bottles import KINDS
from sim_robot.model.world import TABLE_EDGE_X, TABLE_FAR_X, TABLE_HALF_Y

WORLD = "world"
TOOL = "tool"
ROBOT_RGBA = (0.75, 0.76, 0.78, 1.0)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
GEOMS = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "cube",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    CAPSULE: "cylinder",  # drawn as its cylinder
}


def _pose(pos, quat_wxyz) -> f3.FoxPose:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return f3.FoxPose(
        position=f3.Vector3(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
        orientation=f3.Quaternion(x=x, y=y, z=z, w=w),
    )


class RobotFrames:
    """Forward kinematics of the robot's own MJCF into parent -> child link transforms."""

    def __init__(self, desc: s.RobotDescription | None = None) -> None:
        self.desc = desc or cached_description()
        self.xml = self.desc.mjcf
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qpos_of = [m.joint(j.name).qposadr[0] for j in self.desc.joints]
        tool = m.site(self.desc.tool_frame)
        self.tool_body, self.tool_pos = int(tool.bodyid[0]), np.array(tool.pos)
        self.tool_quat = np.array(tool.quat)
        self.bodies = self._robot_bodies()

    def _robot_bodies(self) -> list[int]:
        """The robot's bodies: the subtree under the first body with a robot joint."""
        m = self.model
        first = m.jnt_bodyid[m.joint(s.JOINT_NAMES[0]).id]
        root = first
        while m.body_parentid[root] != 0:
            root = m.body_parentid[root]
        return [b for b in range(1, m.nbody) if self._under(b, root)]

    def _under(self, b: int, root: int) -> bool:
        while b != 0:
            if b == root:
                return True
            b = self.model.body_parentid[b]
        return False

    def name(self, b: int) -> str:
        return WORLD if b == 0 else self.model.body(b).name

    def transforms(self, q, stamp_ns: int) -> f3.FrameTransforms:
        m, d = self.model, self.data
        d.qpos[self.qpos_of] = q
        mujoco.mj_kinematics(m, d)
        t = s.Time.from_ns(stamp_ns)
        out = []
        for b in self.bodies:
            p = int(m.body_parentid[b])
            rel_pos, rel_quat = np.zeros(3), np.zeros(4)
            inv_pos, inv_quat = np.zeros(3), np.zeros(4)
            mujoco.mju_negPose(inv_pos, inv_quat, d.xpos[p], d.xquat[p])
            mujoco.mju_mulPose(rel_pos, rel_quat, inv_pos, inv_quat, d.xpos[b], d.xquat[b])
            out.append(self._transform(t, self.name(p), self.name(b), rel_pos, rel_quat))
        out.append(
            self._transform(t, self.name(self.tool_body), TOOL, self.tool_pos, self.tool_quat)
        )
        return f3.FrameTransforms(transforms=out)

    @staticmethod
    def _transform(t, parent: str, child: str, pos, quat) -> f3.FrameTransform:
        pose = _pose(pos, quat)
        return f3.FrameTransform(timestamp=t, parent_frame_id=parent, child_frame_id=child,
                                 translation=pose.position, rotation=pose.orientation)  # fmt: skip

    def robot_shapes(self, stamp_ns: int) -> list[f3.SceneEntity]:
        """One entity per link with its visible geoms, locked to the link's frame."""
        m, t = self.model, s.Time.from_ns(stamp_ns)
        out = []
        for b in self.bodies:
            ent = f3.SceneEntity(timestamp=t, frame_id=self.name(b), id=f"robot/{self.name(b)}",
                                 frame_locked=True)  # fmt: skip
            for g in range(m.ngeom):
                kind = GEOMS.get(int(m.geom_type[g]))
                if m.geom_bodyid[g] != b or kind is None or m.geom_rgba[g][3] == 0:
                    continue
                size = m.geom_size[g]
                if kind == "cube":
                    dims = 2 * size
                elif kind == "sphere":
                    dims = np.full(3, 2 * size[0])
                else:  # cylinder (capsule: radius, half-length)
                    extra = 2 * size[0] if int(m.geom_type[g]) == CAPSULE else 0
                    dims = np.array([2 * size[0], 2 * size[0], 2 * size[1] + extra])
                rgba = m.geom_rgba[g] if m.geom_matid[g] < 0 else m.mat_rgba[m.geom_matid[g]]
                prim = {
                    "pose": _pose(m.geom_pos[g], m.geom_quat[g]),
                    "size": f3.Vector3(x=dims[0], y=dims[1], z=dims[2]),
                    "color": f3.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                }
                getattr(ent, f"{kind}s").append(
                    {
                        "cube": f3.CubePrimitive,
                        "sphere": f3.SpherePrimitive,
                        "cylinder": f3.CylinderPrimitive,
                    }[kind](**prim)  # fmt: skip
                )
            if ent.cubes or ent.spheres or ent.cylinders:
                out.append(ent)
        return out


def world_entities(truth: s.SimTruth, stamp_ns: int) -> list[f3.SceneEntity]:
    """The table where it really is, and every bottle, in the world frame."""
    t = s.Time.from_ns(stamp_ns)
    scene = truth.scene
    edge = scene.table_edge_x if scene else TABLE_EDGE_X
    top = scene.table_z if scene else None
    out = []
    if top is not None:
        length = TABLE_FAR_X - TABLE_EDGE_X
        table = f3.SceneEntity(timestamp=t, frame_id=WORLD, id="table")
        table.cubes.append(f3.CubePrimitive(
            pose=_pose((edge + length / 2, 0.0, top - 0.02), (1, 0, 0, 0)),
            size=f3.Vector3(x=length, y=2 * TABLE_HALF_Y, z=0.04),
            color=f3.Color(r=0.62, g=0.5, b=0.38)))  # fmt: skip
        out.append(table)
    for obj in truth.objects:
        kind = KINDS.get(obj.kind)
        r, h = (kind.radius, kind.height) if kind else (0.03, 0.2)
        ent = f3.SceneEntity(timestamp=t, frame_id=WORLD, id=f"bottle/{obj.name}")
        ent.cylinders.append(f3.CylinderPrimitive(
            pose=_pose(obj.position, obj.quaternion),
            size=f3.Vector3(x=2 * r, y=2 * r, z=h),
            color=f3.Color(r=0.3, g=0.55, b=0.85)))  # fmt: skip
        out.append(ent)
    return out


def add_3d(src: Path, dst: Path) -> dict[str, int]:
    """Copy `src` to `dst` with /tf, /scene and the robot description added (EpisodeError
    when the episode's own description was tampered with; dst is then not written)."""
    with McapFile(src) as f:
        frames = RobotFrames(recorded_description(f))
        return _copy_with_3d(f.reader, dst, frames)


def _copy_with_3d(reader, dst: Path, frames: RobotFrames) -> dict[str, int]:
    counts = {"tf": 0, "scene": 0}
    with open(dst, "xb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile="", library="pnr recorder foxglove")
        ids: dict[int, int] = {}
        sch_ids: dict[int, int] = {}
        summary = reader.get_summary()
        for sid, sch in (summary.schemas if summary else {}).items():
            sch_ids[sid] = w.register_schema(sch.name, sch.encoding, sch.data)
        for cid, ch in (summary.channels if summary else {}).items():
            ids[cid] = w.register_channel(ch.topic, ch.message_encoding, sch_ids[ch.schema_id],
                                          ch.metadata)  # fmt: skip
        new = {}
        for topic, model in (("/tf", f3.FrameTransforms), ("/scene", f3.SceneUpdate)):
            sid = w.register_schema(model.SCHEMA_NAME, "jsonschema",
                                    json.dumps(s.foxglove_schema(model)).encode())  # fmt: skip
            new[topic] = w.register_channel(topic, "json", sid)
        shapes_done = False
        for _sch, ch, msg in reader.iter_messages(log_time_order=True):
            w.add_message(ids[msg.channel_id], msg.log_time, msg.data, msg.publish_time,
                          msg.sequence)  # fmt: skip
            if ch.topic.endswith("/state/joints"):
                js = s.decode(s.JointState, msg.data)
                tf = frames.transforms(js.position, msg.publish_time)
                w.add_message(new["/tf"], msg.log_time, s.encode(tf), msg.publish_time,
                              counts["tf"])  # fmt: skip
                counts["tf"] += 1
                if not shapes_done:
                    upd = f3.SceneUpdate(entities=frames.robot_shapes(msg.publish_time))
                    w.add_message(new["/scene"], msg.log_time, s.encode(upd), msg.publish_time,
                                  counts["scene"])  # fmt: skip
                    counts["scene"] += 1
                    shapes_done = True
            elif ch.topic.endswith("/sim/truth"):
                truth = s.decode(s.SimTruth, msg.data)
                upd = f3.SceneUpdate(entities=world_entities(truth, msg.publish_time))
                w.add_message(new["/scene"], msg.log_time, s.encode(upd), msg.publish_time,
                              counts["scene"])  # fmt: skip
                counts["scene"] += 1
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for att in reader.iter_attachments():  # the recorded description among them
            w.add_attachment(create_time=att.create_time, log_time=att.log_time, name=att.name,
                             media_type=att.media_type, data=att.data)  # fmt: skip
        w.add_attachment(create_time=0, log_time=0, name="robot_description.xml",
                         media_type="application/xml", data=frames.xml.encode())  # fmt: skip
        w.finish()
    return counts


def plot_3d(path: Path, png: Path, at: float = 0.5) -> None:
    """One moment of a file written by add_3d, drawn from its /tf and /scene alone (what
    the 3D panel gets): links as lines between frame origins, table and bottles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(path, "rb") as f:
        msgs = [(ch.topic, m) for _, ch, m in make_reader(f).iter_messages(
            topics=["/tf", "/scene"], log_time_order=True)]  # fmt: skip
    tfs = [m for t, m in msgs if t == "/tf"]
    moment = tfs[min(int(at * len(tfs)), len(tfs) - 1)]
    tf = s.decode(f3.FrameTransforms, moment.data)
    world = _origins(tf)
    scenes = [s.decode(f3.SceneUpdate, m.data) for t, m in msgs
              if t == "/scene" and m.log_time <= moment.log_time]  # fmt: skip
    ax = plt.figure(figsize=(6, 5)).add_subplot(projection="3d")
    for t in tf.transforms:
        if t.parent_frame_id in world:
            a, b = world[t.parent_frame_id], world[t.child_frame_id]
            ax.plot(*zip(a, b, strict=True), color="0.35", linewidth=3)
    ax.scatter(*world[TOOL], color="red", s=30, label="tool frame")
    latest = {e.id: e for u in scenes for e in u.entities if e.frame_id == WORLD}
    for e in latest.values():
        for c in e.cubes:
            p, sz = c.pose.position, c.size
            xs = [p.x - sz.x / 2, p.x + sz.x / 2]
            ys = [p.y - sz.y / 2, p.y + sz.y / 2]
            gx, gy = np.meshgrid(xs, ys)
            ax.plot_surface(gx, gy, np.full_like(gx, p.z + sz.z / 2), color="tan", alpha=0.5)
        for c in e.cylinders:
            p = c.pose.position
            ax.scatter(p.x, p.y, p.z, color="tab:blue", s=60)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=f"{path.name}: /tf and /scene")
    ax.set_box_aspect((1, 1, 0.8))
    ax.legend(loc="upper left")
    plt.tight_layout()
    plt.savefig(png, dpi=110)
    plt.close()


def _origins(tf: f3.FrameTransforms) -> dict[str, np.ndarray]:
    """Every frame's origin in the world, composed from the parent -> child transforms."""
    by_child = {t.child_frame_id: t for t in tf.transforms}
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {WORLD: (np.zeros(3), np.array([1.0, 0, 0, 0]))}

    def pose(frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame not in out:
            t = by_child[frame]
            pp, pq = pose(t.parent_frame_id)
            r = t.rotation
            p, q = np.zeros(3), np.zeros(4)
            mujoco.mju_mulPose(p, q, pp, pq, [t.translation.x, t.translation.y, t.translation.z],
                               [r.w, r.x, r.y, r.z])  # fmt: skip
            out[frame] = (p, q)
        return out[frame]

    return {name: pose(name)[0] for name in [WORLD, *by_child]}
