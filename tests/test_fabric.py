"""Typed pub/sub, queries and liveliness across real processes on a real Zenoh router."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
import zenoh

import schemas as s
from services.fabric import (
    LivelinessWatcher,
    QueryError,
    TypedPublisher,
    TypedQueryable,
    TypedSubscriber,
    ZenohSettings,
    declare_alive,
    open_session,
    query,
    zenoh_config,
)
from tests.conftest import spawn, stop
from tests.samples import all_messages


@pytest.fixture
def peer(router):
    proc = spawn("-m", "tests.fabric_peer", "--connect", router, "--id", "peer1", ready="ready")
    yield proc
    stop(proc)


def peer_stats(session) -> dict:
    for reply in session.get("test/stats/peer1", timeout=3.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("peer did not answer")


def wait_matched(pub: TypedPublisher, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not pub._pub.matching_status and time.monotonic() < end:
        time.sleep(0.01)
    assert pub._pub.matching_status, f"no subscriber matched {pub.key}"


def test_round_trip_of_every_message_type(session, peer):
    for msg in all_messages():
        name = type(msg).__name__
        sub = TypedSubscriber(session, f"test/out/{name}", type(msg), handler="queue")
        pub = TypedPublisher(session, f"test/in/{name}", type(msg), drop_when_congested=False)
        wait_matched(pub)
        time.sleep(0.05)
        pub.put(msg)
        got = sub.recv(timeout=5.0)
        assert got is not None, f"{name} did not come back"
        assert got[0] == msg
        assert got[1] == f"test/out/{name}"
        sub.close()
        pub.close()


def test_malformed_payloads_are_rejected_and_counted_while_good_ones_flow(session, peer):
    # BLOCK, as the good one: a DROP publisher may drop the 10 MB sample on a busy machine
    # (seen in CI: 5 of 6 rejected), which is Zenoh's choice, not the subscriber's count
    raw = session.declare_publisher(
        "test/in/JointState", congestion_control=zenoh.CongestionControl.BLOCK
    )
    good = TypedPublisher(session, "test/in/JointState", s.JointState, drop_when_congested=False)
    back = TypedSubscriber(session, "test/out/JointState", s.JointState, handler="queue")
    wait_matched(good)
    time.sleep(0.1)
    valid = json.loads(s.encode(all_messages()[0]))
    bad_payloads = [
        os.urandom(200),
        b"",
        json.dumps({**valid, "position": valid["position"][:7]}).encode(),  # wrong shape
        s.encode(all_messages()[0]).replace(b'"position":[0.0', b'"position":[NaN'),
        b"{" + b" " * (10 * 1024 * 1024) + b"}",  # 10 MB
        json.dumps({**valid, "velocity": "fast"}).encode(),
    ]
    received = 0
    for i, bad in enumerate(bad_payloads):
        raw.put(bad)
        good.put(s.JointState(position=[float(i)] * 10, velocity=[0.0] * 10, effort=[0.0] * 10))
        got = back.recv(timeout=5.0)
        assert got is not None, f"good message after bad payload {i} did not come back"
        assert got[0].position[0] == float(i)
        received += 1
    assert received == len(bad_payloads)
    # each bad payload comes on another publisher than the good one after it, and Zenoh
    # orders messages per publisher only: the last may still be on its way (seen in CI)
    end = time.monotonic() + 5.0
    while (stats := peer_stats(session)["JointState"])["rejected"] < len(bad_payloads):
        if time.monotonic() > end:
            break
        time.sleep(0.1)
    assert stats["rejected"] == len(bad_payloads)
    assert stats["received"] == len(bad_payloads)
    assert stats["gaps"] == 0


def test_sequence_gaps_are_counted(session):
    sub = TypedSubscriber(session, "test/gaps", s.Wrench, handler="queue")
    pub = TypedPublisher(session, "test/gaps", s.Wrench, drop_when_congested=False)
    wait_matched(pub)
    w = all_messages()[1]
    raw = session.declare_publisher("test/gaps")
    for seq in [0, 1, 2, 5, 6, 10]:  # 3, 4, 7, 8, 9 missing
        raw.put(s.encode(w.model_copy(update={"seq": seq})))
    for _ in range(6):
        assert sub.recv(timeout=3.0) is not None
    assert sub.stats.received == 6
    assert sub.stats.gaps == 5
    pub.put(w)  # a second publisher (own source id) starting at 0 is no gap and no restart
    assert sub.recv(timeout=3.0) is not None
    assert sub.stats.gaps == 5


def test_latest_handler_keeps_only_the_newest(session):
    sub = TypedSubscriber(session, "test/latest", s.JointState, handler="latest")
    pub = TypedPublisher(session, "test/latest", s.JointState, drop_when_congested=False)
    wait_matched(pub)
    for i in range(20):
        pub.put(s.JointState(position=[float(i)] * 10, velocity=[0.0] * 10, effort=[0.0] * 10))
    time.sleep(0.3)
    got = sub.recv(timeout=1.0)
    assert got is not None and got[0].position[0] == 19.0
    assert sub.recv(timeout=0.05) is None


def test_publisher_refuses_the_wrong_model(session):
    pub = TypedPublisher(session, "test/x", s.JointState)
    with pytest.raises(TypeError):
        pub.put(all_messages()[1])  # a Wrench


def test_queryable_answers_and_rejects_bad_requests(session):
    def handle(req: s.ControlRequest) -> s.ControlReply:
        return s.ControlReply(ok=True, owner=req.client_id, source=req.source)

    q = TypedQueryable(session, "test/control", s.ControlRequest, handle)
    req = s.ControlRequest(action=s.ControlAction.CLAIM, client_id="me", source="teleop")
    reply = query(session, "test/control", req, s.ControlReply)
    assert reply.ok and reply.owner == "me" and reply.source == s.CommandSource.TELEOP
    replies = list(session.get("test/control", payload=b"not json", timeout=2.0))
    assert replies and replies[0].err is not None
    assert "ControlRequest" in replies[0].err.payload.to_string()
    assert q.rejected == 1
    with pytest.raises(QueryError, match="no reply"):
        query(session, "test/nobody", req, s.ControlReply, timeout=0.3)


def test_liveliness_reports_a_killed_process_within_one_second(session, router):
    watcher = LivelinessWatcher(session)
    events: list[tuple[str, str, bool, float]] = []
    watcher._on_change = lambda k, i, a: events.append((k, i, a, time.monotonic()))
    proc = spawn("-m", "tests.fabric_peer", "--connect", router, "--id", "victim", ready="ready")
    try:
        assert watcher.wait_for("test", "victim", timeout=5.0)
        assert ("router", "router") in watcher.alive()
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        assert watcher.wait_for("test", "victim", alive=False, timeout=1.0)
        vanished = [e for e in events if e[:3] == ("test", "victim", False)]
        assert vanished and vanished[0][3] - t_kill < 1.0
    finally:
        stop(proc)
        watcher.close()


def test_token_undeclared_is_reported_gone(session, router):
    watcher = LivelinessWatcher(session, "alive/unit/**")
    other = open_session(ZenohSettings(connect=[router]))
    try:
        token = declare_alive(other, "unit", "one")
        assert watcher.wait_for("unit", "one", timeout=3.0)
        token.undeclare()
        assert watcher.wait_for("unit", "one", alive=False, timeout=3.0)
    finally:
        other.close()


def test_config_defaults_and_zenoh_config_env(tmp_path, monkeypatch):
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)
    conf = zenoh_config(ZenohSettings())
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    router = zenoh_config(ZenohSettings(mode="router"))
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9999"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(path))
    conf = zenoh_config(ZenohSettings())
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9999"]
    conf = zenoh_config(ZenohSettings(connect=["tcp/127.0.0.1:1234"]))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1234"]
    monkeypatch.setenv("ZENOH_CONFIG", str(tmp_path / "missing.json5"))
    with pytest.raises(FileNotFoundError):
        zenoh_config(ZenohSettings())


def test_plain_zenoh_subscriber_can_decode_images(session):
    import cv2
    import numpy as np

    from tests.samples import jpeg_bytes

    got: list[zenoh.Sample] = []
    plain = session.declare_subscriber("test/img", lambda smp: got.append(smp))
    pub = TypedPublisher(session, "test/img", s.CompressedImage)
    wait_matched(pub)
    pub.put(s.CompressedImage.make(5, "head", jpeg_bytes(480, 640)))
    end = time.monotonic() + 3
    while not got and time.monotonic() < end:
        time.sleep(0.01)
    assert got, "no image arrived"
    smp = got[0]
    assert str(smp.encoding).startswith("image/jpeg")
    img = cv2.imdecode(np.frombuffer(smp.payload.to_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    header = json.loads(smp.attachment.to_bytes())
    assert header["frame_id"] == "head" and header["timestamp"] == {"sec": 0, "nsec": 5}
    plain.undeclare()


def _python(code: str):
    """`python -c code` from the repo root, its stdout a text pipe."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    return subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )


def test_a_second_sigterm_does_not_cut_the_clean_up_short():
    code = (
        "import signal, sys, time\n"
        "from services.fabric.cli import raise_interrupt\n"
        "signal.signal(signal.SIGTERM, raise_interrupt)\n"
        "try:\n"
        "    print('ready', flush=True); time.sleep(30)\n"
        "except KeyboardInterrupt:\n"
        "    print('cleaning', flush=True); time.sleep(1.0); print('clean', flush=True)\n"
        "    sys.exit(130)\n"
    )
    proc = _python(code)
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    assert proc.stdout.readline().strip() == "cleaning"
    proc.send_signal(signal.SIGTERM)  # e.g. a second `kill` or docker stop's repeat
    assert proc.wait(10) == 130 and proc.stdout.read().strip() == "clean"


def test_exit_within_ends_a_process_whose_clean_up_holds_the_gil():
    """A Zenoh close can block in native code without releasing the GIL (zenoh-python
    #434, #188): the deadline's timer thread then never runs, so the deadline must not
    need the interpreter."""
    code = (
        "import ctypes\n"
        "from services.fabric.cli import exit_within\n"
        "exit_within(1.0)\n"
        "print('blocking', flush=True)\n"
        "ctypes.PyDLL(None).sleep(60)  # native, the GIL held throughout\n"
    )
    proc = _python(code)
    try:
        assert proc.stdout.readline().strip() == "blocking"
        proc.wait(15)  # 1 s deadline + the backstop's margin, not the 60 s sleep
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGALRM
