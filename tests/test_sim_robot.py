"""The robot process over real Zenoh: rates, payloads, ownership, safety, watchdog, lockstep."""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict

import cv2
import jsonschema
import numpy as np
import pytest
import zenoh

import schemas as s
from schemas import keys
from services.fabric import TypedPublisher, TypedSubscriber, query
from tests.conftest import spawn, stop

RID = "ghost-01"
RATE_WINDOW_S = float(os.environ.get("PNR_RATE_WINDOW_S", "30"))


def start_robot(router: str, *args: str):
    return spawn("-m", "sim_robot", "--connect", router, *args, ready="ready", timeout=90)


class Client:
    """Test-side robot client on the fabric (like a teleop or policy process would be)."""

    def __init__(self, session, client_id: str = "tester"):
        self.z = session
        self.id = client_id
        self.joints = TypedSubscriber(
            session, keys.joints(RID), s.JointState, handler="queue", capacity=100_000
        )
        self.status = TypedSubscriber(
            session, keys.status(RID), s.RobotStatus, handler="queue", capacity=10_000
        )
        self.wrench = TypedSubscriber(
            session, keys.wrench(RID), s.Wrench, handler="queue", capacity=100_000
        )
        self.cmd = TypedPublisher(
            session, keys.cmd_joints(RID), s.JointCommand, drop_when_congested=False
        )

    def control(self, action: str, client_id: str | None = None) -> s.ControlReply:
        req = s.ControlRequest(action=action, client_id=client_id or self.id, source="teleop")
        return query(self.z, keys.control(RID), req, s.ControlReply, timeout=5.0)

    def latest_joints(self, timeout: float = 3.0) -> s.JointState:
        self.joints.drain()
        msg = self.joints.recv(timeout=timeout)
        assert msg is not None, "no joint state"
        return msg[0]

    def send(self, position, sender: str | None = None, tick: int | None = None) -> None:
        self.cmd.put(
            s.JointCommand(
                position=list(map(float, position)),
                source="teleop",
                sender=sender or self.id,
                tick=tick,
            )
        )

    def last_status(self, timeout: float = 3.0) -> s.RobotStatus:
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            got = self.status.recv(timeout=0.2)
            if got is not None:
                last = got[0]
            elif last is not None:
                break
        assert last is not None, "no status"
        return last

    def stream(self, position, seconds: float, sender: str | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.send(position, sender)
            time.sleep(0.02)


@pytest.fixture
def robot(router):
    proc = start_robot(router, "--no-cameras", "--scenario", "2")
    yield proc
    stop(proc)


@pytest.fixture
def client(session, robot):
    c = Client(session)
    c.latest_joints(timeout=10)
    return c


def test_streams_at_nominal_rates_to_a_plain_zenoh_subscriber(router):
    proc = start_robot(router, "--scenario", "1")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    plain = zenoh.open(conf)
    samples: dict[str, list[tuple[bytes, bytes | None]]] = defaultdict(list)

    def on_sample(smp: zenoh.Sample) -> None:
        att = smp.attachment
        samples[str(smp.key_expr)].append((smp.payload.to_bytes(), att.to_bytes() if att else None))

    try:
        time.sleep(3.0)  # let the robot and its camera workers reach steady state
        sub = plain.declare_subscriber(f"robot/{RID}/**", on_sample)
        time.sleep(RATE_WINDOW_S)
        sub.undeclare()
    finally:
        plain.close()
        stop(proc)
    nominal = {t.key(RID): t.rate_hz for t in keys.TOPICS if t.rate_hz}
    expected = [
        keys.joints(RID),
        keys.wrench(RID),
        keys.camera_gripper(RID),
        keys.camera_head(RID),
        keys.status(RID),
        keys.sim_truth(RID),
    ]
    # rates on the robot's own stamps: how often it publishes per second of its clock,
    # whatever a busy test machine does to arrival times; a camera frame the robot could
    # not render in time is skipped and counted in its status, and counts as published
    statuses = [s.from_wire(s.RobotStatus, p, a) for p, a in samples[keys.status(RID)]]
    assert len(statuses) > 2, "no status"
    first, last = statuses[0], statuses[-1]
    span_s = (last.stamp_ns - first.stamp_ns) / 1e9
    assert 0.8 <= (len(statuses) - 1) / span_s <= 1.3  # 1 Hz plus on-change updates
    for key in expected:
        if key == keys.status(RID):
            continue
        model = keys.topic_for_key(key, RID).model
        stamps = [s.from_wire(model, p, a).stamp_ns for p, a in samples[key]]
        assert len(stamps) > 2, f"{key}: nothing received"
        assert stamps == sorted(stamps), key
        inside = [t for t in stamps if first.stamp_ns < t <= last.stamp_ns]
        skipped = 0
        if model is s.CompressedImage:
            cam = "head" if key.endswith("head") else "gripper"
            field = f"{cam}_frames_skipped"
            skipped = getattr(last, field) - getattr(first, field)
        rate = (len(inside) + skipped) / span_s
        assert rate == pytest.approx(nominal[key], rel=0.03), (key, rate, skipped)
    for key, items in samples.items():
        topic = keys.topic_for_key(key, RID)
        assert topic is not None, key
        for payload, att in items[:20]:
            if topic.model is s.CompressedImage:
                img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape[0] == 480, key
                assert img.shape[1] == (1280 if key.endswith("head") else 640)
                jsonschema.validate(
                    json.loads(s.encode(s.from_wire(s.CompressedImage, payload, att))),
                    s.json_schema(s.CompressedImage),
                )
            else:
                jsonschema.validate(json.loads(payload), s.json_schema(topic.model))


def test_only_the_owner_moves_the_robot(client):
    start = np.array(client.latest_joints().position)
    assert client.control("query").owner is None
    assert client.control("claim").ok
    assert client.control("query").owner == "tester"
    target = start.copy()
    target[1] += 0.2
    client.stream(target, 0.6, sender="intruder")
    now = np.array(client.latest_joints().position)
    # The commanded joint stays put; the others may still settle by a few mrad after start.
    assert abs(now[1] - start[1]) < 1e-3
    assert np.max(np.abs(now - start)) < 1e-2
    st = client.last_status()
    assert st.rejected_commands >= 10
    assert "not the control owner" in (st.last_reject_reason or "")
    assert st.owner == "tester"
    assert not client.control("release", "intruder").ok
    nameless = s.ControlRequest(action="release")  # a release must name the owner
    assert not query(client.z, keys.control(RID), nameless, s.ControlReply, timeout=5.0).ok
    taken = client.control("claim", "intruder")  # held: a plain claim is refused
    assert not taken.ok and taken.owner == "tester" and "pre-empt" in taken.reason
    assert client.control("claim").ok  # the owner may renew its own claim
    assert client.control("preempt", "supervisor").ok  # what the supervisor does
    assert client.control("query").owner == "supervisor"
    assert not client.control("release").ok  # the old owner no longer may
    assert client.control("release", "supervisor").ok
    assert client.control("query").owner is None


def test_safety_clamps_rejects_and_holds(client, session):
    assert client.control("claim").ok
    start = np.array(client.latest_joints().position)
    over = start.copy()
    over[8] = over[9] = 0.08  # beyond the finger range: clamped to 0.05
    client.stream(over, 0.8)
    now = np.array(client.latest_joints().position)
    assert 0.0495 < now[8] <= 0.0501 and 0.0495 < now[9] <= 0.0501
    assert any("clamped" in f for f in client.last_status().faults)

    before = client.last_status().rejected_commands
    base = np.array(client.latest_joints().position)
    jump = base.copy()
    jump[1] += 0.6
    client.stream(jump, 0.3)
    raw = session.declare_publisher(keys.cmd_joints(RID))
    bad = json.loads(
        s.encode(s.JointCommand(position=list(base), source="teleop", sender="tester"))
    )
    text = json.dumps({**bad, "position": [1e9] + bad["position"][1:]})
    nan_cmd = text.replace("1000000000.0", "NaN").encode()
    assert b"NaN" in nan_cmd
    for payload in (
        nan_cmd,
        json.dumps({**bad, "position": bad["position"][:9]}).encode(),
        b"\x00",
    ):
        raw.put(payload)
    time.sleep(0.3)
    st = client.last_status()
    assert st.rejected_commands >= before + 3
    now = np.array(client.latest_joints().position)
    assert np.max(np.abs(now - base)) < 2e-3, "robot moved on an invalid command"

    # watchdog: a moving command stream that stops -> hold within 100 ms of sim time
    pos = np.array(client.latest_joints().position)
    client.status.drain()
    t_last = 0.0
    for _ in range(40):
        pos[1] += 0.01
        client.send(pos)
        t_last = time.time_ns()
        time.sleep(0.02)
    holding = None
    end = time.monotonic() + 3
    while time.monotonic() < end:
        got = client.status.recv(timeout=0.5)
        if got and got[0].mode == s.RobotMode.HOLDING:
            holding = got[0]
            break
    assert holding is not None, "no hold after commands stopped"
    assert (holding.stamp_ns - t_last) / 1e6 <= 100 + 5  # the watchdog, plus delivery slack
    time.sleep(0.3)
    v = np.array(client.latest_joints().velocity)
    assert np.max(np.abs(v)) < 0.05


def run_lockstep(
    client: Client, ticks: int = 100, claim_after_s: float = 0.0, answer_after_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    time.sleep(claim_after_s)
    assert client.control("claim").ok
    time.sleep(answer_after_s)  # an owner still loading: tick 0 waits for its answer
    client.joints.drain()
    client.wrench.drain()
    joints, wrench = [], []
    last = None
    while len(joints) < ticks:
        got = client.joints.recv(timeout=5.0)
        assert got is not None, "lockstep robot stopped"
        js = got[0]
        if js.tick == last:
            continue  # answered (tick 0 repeats until the robot has an owner)
        if last is None:  # the first owner after a reset starts at tick 0, however late
            assert js.tick == 0 and js.stamp_ns == 0, (js.tick, js.stamp_ns)
        last = js.tick
        q = np.array(js.position)
        step = len(joints)
        target = q.copy()
        target[1] = 0.2 * np.sin(step / 15)
        target[8:] = 0.045 - 0.0003 * step
        joints.append(js.position)
        client.send(target, tick=js.tick)
    time.sleep(0.2)
    while (w := client.wrench.recv(timeout=0.2)) is not None:
        wrench.append(w[0].force + w[0].torque + [w[0].stamp_ns])
    client.control("release")
    return np.array(joints), np.array(wrench)


def test_lockstep_is_bit_identical_across_runs(router, session):
    proc = start_robot(router, "--no-cameras", "--clock", "lockstep", "--scenario", "4")
    try:
        c = Client(session)
        c.latest_joints(timeout=10)
        runs = []
        # the second claim comes 25 idle ticks late, and its first answer 1.5 s after the
        # claim, past lockstep_timeout_s: neither may matter
        for late in (0.0, 0.5):
            reply = query(
                session, keys.sim_reset(RID), s.SimResetRequest(seed=4), s.SimResetReply, timeout=30
            )
            assert reply.ok
            runs.append(run_lockstep(c, claim_after_s=late, answer_after_s=3 * late))
        (j1, w1), (j2, w2) = runs
        assert np.array_equal(j1, j2)
        n = min(len(w1), len(w2))
        assert n >= 70  # 40 Hz over 100 ticks of 20 ms
        assert np.array_equal(w1[:n], w2[:n])
        assert np.ptp(j1[:, 1]) > 0.1  # the commands really moved the arm
        st = c.last_status()
        assert st.clock == s.ClockMode.LOCKSTEP
    finally:
        stop(proc)


def test_reset_loads_a_scenario_and_rejects_unknown_kinds(client, session):
    truth = TypedSubscriber(session, keys.sim_truth(RID), s.SimTruth, handler="latest")
    reply = query(
        session,
        keys.sim_reset(RID),
        s.SimResetRequest(seed=5, split="untrained"),
        s.SimResetReply,
        timeout=30,
    )
    assert reply.ok and reply.seed == 5
    kinds = reply.scenario["kinds"]
    assert len(kinds) == 4
    time.sleep(0.5)
    t = truth.recv(timeout=3)
    assert t is not None
    assert [o.kind for o in t[0].objects] == kinds
    assert t[0].objects[0].tilt_deg == pytest.approx(90, abs=3)
    bad = query(
        session,
        keys.sim_reset(RID),
        s.SimResetRequest(seed=5, kinds=["beer_keg"]),
        s.SimResetReply,
        timeout=30,
    )
    assert not bad.ok and "unknown bottle kinds" in bad.reason
    assert client.last_status().scenario_seed == 5
