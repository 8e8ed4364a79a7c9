"""deploy view: a protocol client connects to the live Foxglove WebSocket of a running
robot, sees the robot's channels, /tf and /scene advertised, and receives messages."""

from __future__ import annotations

import json
import struct
import time

from websockets.sync.client import connect

import schemas as s
from schemas import scene3d as f3
from tests.conftest import free_port, spawn, stop

RID = "ghost-01"


def test_a_foxglove_client_sees_the_live_robot(router):
    """The viewer connects before the robot runs (as one that opens Foxglove first): every
    channel is advertised at once and its subscriptions hold when the messages come."""
    port = free_port()
    procs = [
        spawn("-m", "deploy", "view", "--connect", router, "--port", str(port), ready="ready",
              timeout=60),
    ]  # fmt: skip
    try:
        ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1",
                     "foxglove.websocket.v1"], max_size=2**24).__enter__()  # fmt: skip
        channels: dict[str, dict] = {}
        end = time.monotonic() + 20
        want = {"/tf", "/scene", f"robot/{RID}/state/joints", f"robot/{RID}/sim/truth"}
        while time.monotonic() < end and not want <= set(channels):
            msg = ws.recv(timeout=5)
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in doc["channels"]})
        assert want <= set(channels), sorted(channels)
        assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
        subs = {1: "/tf", 2: f"robot/{RID}/state/joints", 3: "/scene"}
        wanted = [{"id": sid, "channelId": channels[t]["id"]} for sid, t in subs.items()]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
        got: dict[str, list[bytes]] = {t: [] for t in subs.values()}
        robot = ["--clock", "realtime", "--no-cameras", "--scenario", "3"]
        procs.append(spawn("-m", "sim_robot", "--connect", router, *robot, ready="ready",
                           timeout=90))  # fmt: skip

        def shapes_seen() -> bool:  # the robot's shapes come every 2 s
            return any(b'"robot/' in m for m in got["/scene"])

        end = time.monotonic() + 20
        while time.monotonic() < end and not (
            all(len(v) >= 3 for v in got.values()) and shapes_seen()
        ):
            msg = ws.recv(timeout=5)
            if isinstance(msg, bytes) and msg[0] == 1:  # MessageData: op, sub id, log time, data
                sid, _log_time = struct.unpack_from("<IQ", msg, 1)
                got[subs[sid]].append(msg[13:])
        assert all(len(v) >= 3 for v in got.values()), {k: len(v) for k, v in got.items()}
        tf = s.decode(f3.FrameTransforms, got["/tf"][-1])
        assert {"tool", "link7"} <= {t.child_frame_id for t in tf.transforms}
        js = s.decode(s.JointState, got[f"robot/{RID}/state/joints"][-1])
        assert len(js.position) == 10
        ids = {e.id for m in got["/scene"] for e in s.decode(f3.SceneUpdate, m).entities}
        assert "table" in ids and any(i.startswith("robot/") for i in ids), ids
        ws.close()
    finally:
        for p in reversed(procs):
            stop(p)
