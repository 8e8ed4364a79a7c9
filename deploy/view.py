"""`python -m deploy view`: a running stack, live in Foxglove.

Serves the Foxglove WebSocket protocol (foxglove-sdk) on one port: every key of
`robot/{rid}/**` as a channel with its Foxglove-compatible schema, plus `/tf` (the
robot's link frames from each JointState) and `/scene` (robot shapes, table and
bottles from SimTruth), the same channels `recorder foxglove` writes into a file.
Open Foxglove, "Open connection", Foxglove WebSocket, ws://HOST:8765.
"""

from __future__ import annotations

import json
import logging
import time

import foxglove
import zenoh

import schemas as s
from recorder.scene3d import RobotFrames, world_entities
from schemas import keys
from schemas import scene3d as f3

log = logging.getLogger(__name__)
SHAPES_EVERY_S = 2.0  # the robot's shapes again, for viewers that connect later


def _schema(model: type[s.Message]) -> foxglove.Schema:
    data = json.dumps(s.foxglove_schema(model)).encode()
    return foxglove.Schema(name=s.schema_name(model), encoding="jsonschema", data=data)


class LiveView:
    """Zenoh samples of one robot -> Foxglove channels, on Zenoh's threads (short work)."""

    def __init__(self, z: zenoh.Session, rid: str, host: str, port: int):
        self.rid = keys.check_id(rid)
        # Every channel exists before the server does: one made on a topic's first sample
        # while a client was connecting was advertised to it and then refused its
        # subscription ("unknown channel", foxglove-sdk; CI at ec0a6ad saw it).
        self.channels = {
            t.key(self.rid): foxglove.Channel(
                t.key(self.rid), schema=_schema(t.model), message_encoding="json"
            )
            for t in keys.TOPICS
        }
        self.tf = foxglove.Channel(
            "/tf", schema=_schema(f3.FrameTransforms), message_encoding="json"
        )
        self.scene = foxglove.Channel(
            "/scene", schema=_schema(f3.SceneUpdate), message_encoding="json"
        )
        self.server = foxglove.start_server(name=f"pnr {rid}", host=host, port=port)
        self.port = self.server.port
        self.frames = RobotFrames()
        self.rejected = 0
        self._shapes_at = 0.0
        self.sub = z.declare_subscriber(f"robot/{self.rid}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = keys.topic_for_key(key, self.rid)
        if topic is None:
            return
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        try:
            msg = s.from_wire(topic.model, sample.payload.to_bytes(), att)
        except s.DecodeError as err:
            self.rejected += 1
            if self.rejected <= 10:
                log.warning("rejected %s: %s", key, err)
            return
        now = time.time_ns()
        self.channels[key].log(s.encode(msg), log_time=now)
        if isinstance(msg, s.JointState):
            self.tf.log(s.encode(self.frames.transforms(msg.position, now)), log_time=now)
            if time.monotonic() - self._shapes_at >= SHAPES_EVERY_S:
                self._shapes_at = time.monotonic()
                shapes = f3.SceneUpdate(entities=self.frames.robot_shapes(now))
                self.scene.log(s.encode(shapes), log_time=now)
        elif isinstance(msg, s.SimTruth):
            update = f3.SceneUpdate(entities=world_entities(msg, now))
            self.scene.log(s.encode(update), log_time=now)

    def close(self) -> None:
        self.sub.undeclare()
        self.server.stop()
