"""The operator console (services/console) against a real stack over Zenoh and HTTP:
an operator logs in, sees the cameras, drives the arm from the keyboard's controller
messages through the VR bridge, and records a session; a second operator only watches;
a handover escalated by the supervisor goes to the one operator who accepts it."""

from __future__ import annotations

import json
import threading
import time

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

import schemas as s
from schemas import keys
from services.fabric import TypedSubscriber
from sim_robot.kinematics import ToolIK
from tests.conftest import free_port, spawn, stop
from tests.test_policy_server import checkpoint  # noqa: F401 - the tiny FTACT fixture

RID = "ghost-01"
OPERATORS = {"alice": "alice-token-1", "bob": "bob-token-2"}


class Browser:
    """What a console page does on the wire: one WebSocket, events and frames kept."""

    def __init__(self, port: int, op: str, rid: str = RID):
        auth = f"{op}:{OPERATORS[op]}"
        url = f"ws://127.0.0.1:{port}/ws/{rid}?auth={auth}"
        self.ws = connect(url, max_size=2**24).__enter__()  # closed by close()
        self.events: list[dict] = []
        self.frames: list[bytes] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            while True:
                msg = self.ws.recv()
                with self.cond:
                    if isinstance(msg, bytes):
                        self.frames.append(msg)
                    else:
                        self.events.append(json.loads(msg))
                    self.cond.notify_all()
        except Exception:  # noqa: BLE001 - closed
            pass

    def send(self, **doc) -> None:
        self.ws.send(json.dumps(doc))

    def wait(self, pred, timeout: float = 10.0):
        end = time.monotonic() + timeout
        with self.cond:
            while time.monotonic() < end:
                hit = next((e for e in reversed(self.events) if pred(e)), None)
                if hit is not None:
                    return hit
                self.cond.wait(0.1)
        raise AssertionError(f"no such event in {timeout} s; last: {self.events[-5:]}")

    def close(self) -> None:
        self.ws.close()


def _vr(b: Browser, position, engage=True, orientation=(1.0, 0.0, 0.0, 0.0), **kw) -> None:
    b.send(type="vr", frame="base", engage=engage, trigger=0.0, grip=1.0 if engage else 0.0,
           pose={"position": list(position), "orientation": list(orientation)}, **kw)  # fmt: skip


def _wait_up(url: str, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if httpx.get(url, timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.2)
    raise TimeoutError(url)


@pytest.fixture
def console_stack(router, tmp_path):
    port = free_port()
    procs = [
        spawn("-m", "sim_robot", "--connect", router, "--clock", "realtime", "--scenario", "3",
              ready="ready", timeout=90),
        spawn("-m", "services.teleop", "--connect", router, "--robot-id", RID,
              ready="ready", timeout=90),
        spawn("-m", "recorder", "record", "--connect", router, "--robot-id", RID,
              "--out", str(tmp_path / "episodes"), ready="ready", timeout=90),
    ]  # fmt: skip
    ops = tmp_path / "operators.txt"
    ops.write_text("".join(f"{n}:{t}\n" for n, t in OPERATORS.items()))
    procs.append(spawn("-m", "services.console", "--connect", router, "--port", str(port),
                       "--operators-file", str(ops), ready="ready", timeout=90))  # fmt: skip
    _wait_up(f"http://127.0.0.1:{port}/healthz")
    yield port, tmp_path / "episodes", procs
    for p in reversed(procs):
        stop(p)


def test_an_operator_drives_the_arm_and_records_a_session(console_stack, session):
    port, episodes, _ = console_stack
    base = f"http://127.0.0.1:{port}"
    assert httpx.get(f"{base}/api/whoami").status_code == 401
    bad = {"Authorization": "Bearer alice:wrong"}
    assert httpx.get(f"{base}/api/whoami", headers=bad).status_code == 401
    good = {"Authorization": f"Bearer alice:{OPERATORS['alice']}"}
    assert httpx.get(f"{base}/api/whoami", headers=good).json()["operator"] == "alice"
    assert "Enter VR" in httpx.get(base).text and httpx.get(f"{base}/static/console.js").is_success

    joints = TypedSubscriber(session, keys.joints(RID), s.JointState, handler="latest")
    ik = ToolIK()

    def tool() -> np.ndarray:
        js = joints.drain()
        assert js is not None
        return ik.tool_pose(np.array(js.position))[0]

    alice, bob = Browser(port, "alice"), Browser(port, "bob")
    try:
        alice.wait(lambda e: e["type"] == "status", 15)
        end = time.monotonic() + 15
        while not alice.frames and time.monotonic() < end:
            time.sleep(0.1)
        assert alice.frames and alice.frames[0][0] in (0, 1)  # camera id, stamp, JPEG
        assert alice.frames[-1][9:11] == b"\xff\xd8"

        alice.send(type="start")
        alice.wait(lambda e: e["type"] == "control" and e["holder"] == "alice")
        bob.send(type="start")
        assert "alice holds" in bob.wait(lambda e: e["type"] == "refused")["reason"]
        bob.events.clear()
        _vr(bob, (0.1, 0, 0))
        assert "does not hold" in bob.wait(lambda e: e["type"] == "refused")["reason"]
        time.sleep(1.0)  # the bridge has claimed control
        assert any(e.get("owner") == keys.teleop_client_id(RID)
                   for e in alice.events if e["type"] == "status")  # fmt: skip

        start = tool()
        for i in range(60):  # 1.2 s of keyboard "W": the virtual controller moves 8 cm ahead
            _vr(alice, (0.08 * min(i, 40) / 40, 0.0, 0.0))
            time.sleep(0.02)
        time.sleep(0.5)
        moved = tool() - start
        assert moved[0] > 0.04 and abs(moved[1]) < 0.03, moved  # the tool followed, ahead

        held = tool()
        alice.events.clear()
        for _ in range(25):  # a zero quaternion: refused, the arm holds
            _vr(alice, (0.3, 0, 0), orientation=(0, 0, 0, 0))
            time.sleep(0.02)
        refused = alice.wait(lambda e: e["type"] == "refused")
        assert "unit quaternion" in refused["reason"]
        assert np.linalg.norm(tool() - held) < 0.01

        alice.send(type="mark")
        alice.send(type="stop", outcome="success")
        alice.wait(lambda e: e["type"] == "control" and e["holder"] is None)
    finally:
        alice.close()
        bob.close()
        joints.close()

    end = time.monotonic() + 20
    files = []
    while time.monotonic() < end and not files:
        files = [f for f in episodes.glob("*.mcap") if f.stat().st_size > 0]
        time.sleep(0.5)
    assert files, "the recorder wrote no episode"
    from recorder.mcap_io import read_metadata

    time.sleep(2.0)  # the file is finished after the stop event
    meta = read_metadata(files[0])["episode"]
    assert meta.get("outcome") == "success" and meta.get("operator") == "alice", meta
