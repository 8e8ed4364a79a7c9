"""End to end over Zenoh and HTTP: a recovery with a tiny FTACT escalates and the operator
finishes it; killing the policy server mid-recovery escalates at once."""

from __future__ import annotations

import signal
import time

import httpx
import numpy as np
import pytest

import schemas as s
from deploy.demo import wait_http
from schemas import keys
from services.fabric import TypedSubscriber
from sim_robot.judge import StageJudge
from tests.conftest import free_port, queued, spawn, stop

RID = "ghost-01"
TOKEN = "e2e-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def start_stack(router, tmp_path, ckpt, monkeypatch, operator: bool):
    port = free_port()
    monkeypatch.setenv("PNR_API_TOKEN", TOKEN)  # the spawned supervisor inherits it
    procs = [
        spawn(
            "-m",
            "sim_robot",
            "--connect",
            router,
            "--clock",
            "lockstep",
            "--scenario",
            "4",
            ready="ready",
            timeout=90,
        ),
        spawn("-m", "services.policy_server", "--connect", router, ready="ready", timeout=90),
        spawn(
            "-m",
            "services.supervisor",
            "--connect",
            router,
            "--port",
            str(port),
            "--db",
            str(tmp_path / "sup.sqlite"),
            "--checkpoint",
            str(ckpt),
            ready="ready",
            timeout=90,
        ),
    ]
    if operator:
        procs.append(
            spawn(
                "-m",
                "services.teleop",
                "--scripted",
                "--connect",
                router,
                ready="standby",
                timeout=90,
            )
        )
    base = f"http://127.0.0.1:{port}"
    wait_http(base, 30)
    return base, procs


@pytest.fixture
def stack(router, tmp_path, checkpoint, monkeypatch):
    base, procs = start_stack(router, tmp_path, checkpoint, monkeypatch, operator=True)
    yield base, procs
    for p in reversed(procs):
        stop(p)


@pytest.fixture
def stack_without_operator(router, tmp_path, checkpoint, monkeypatch):
    base, procs = start_stack(router, tmp_path, checkpoint, monkeypatch, operator=False)
    yield base, procs
    for p in reversed(procs):
        stop(p)


def wait_state(base: str, rid: str, states, timeout: float) -> dict:
    end = time.monotonic() + timeout
    doc = {}
    while time.monotonic() < end:
        doc = httpx.get(f"{base}/v1/recoveries/{rid}", timeout=5, headers=AUTH).json()
        if doc["state"] in states:
            return doc
        time.sleep(0.2)
    raise AssertionError(f"{rid} never reached {states}: {doc}")


@pytest.mark.timeout(600)  # its stack's start-up counts too: 160 s on CI's two workers
def test_tiny_policy_fails_a_stage_and_the_operator_finishes(stack, session):
    base, _ = stack
    truth = TypedSubscriber(
        session, keys.sim_truth(RID), s.SimTruth, handler="queue", capacity=100_000
    )
    r = httpx.post(
        f"{base}/v1/recoveries",
        json={"robot_id": RID, "case": "fallen_bottle"},
        headers=AUTH,
        timeout=10,
    )
    assert r.status_code == 202, r.text
    rid = r.json()["id"]
    doc = wait_state(base, rid, ("escalated", "resolved_by_operator", "failed"), 120)
    assert doc["escalation"] is not None, doc
    assert doc["escalation"]["stage"] == "pick" and doc["escalation"]["why"]
    doc = wait_state(base, rid, ("resolved_by_operator", "failed"), 180)
    assert doc["state"] == "resolved_by_operator", doc["reason"]
    kinds = [e["kind"] for e in doc["events"]]
    for k in (
        "created",
        "stage_started",
        "stage_failed",
        "escalated",
        "handover_accepted",
        "finished",
    ):
        assert k in kinds, kinds
    time.sleep(3.0)  # the judge wants the bottle standing for 2 s
    judge = StageJudge()
    for msg in queued(truth):
        result = judge.update(msg)
    assert result.success, result.as_dict()  # the bottle stands where the operator put it


def test_killing_the_policy_server_escalates_and_the_robot_holds(stack_without_operator, session):
    base, procs = stack_without_operator
    policy = procs[1]
    joints = TypedSubscriber(session, keys.joints(RID), s.JointState, handler="latest")
    r = httpx.post(
        f"{base}/v1/recoveries",
        json={"robot_id": RID, "case": "fallen_bottle"},
        headers=AUTH,
        timeout=10,
    )
    rid = r.json()["id"]
    wait_state(base, rid, ("running",), 60)
    time.sleep(2.0)  # the policy is commanding
    policy.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    doc = wait_state(base, rid, ("escalated", "failed"), 10)
    took = time.monotonic() - killed
    print(f"escalated {took * 1e3:.0f} ms after SIGKILL of the policy server")
    assert doc["state"] == "escalated" and doc["escalation"]["why"] == "policy server went offline"
    assert took < 2.0, took  # measured figure: docs/BENCHMARKS.md
    time.sleep(0.5)
    before = np.array(joints.recv(timeout=3)[0].position)
    time.sleep(1.5)
    after = np.array(joints.recv(timeout=3)[0].position)
    assert np.max(np.abs(after - before)) < 5e-3  # held: no owner, no motion


@pytest.mark.timeout(600)
def test_the_operator_hands_back_and_the_policy_resumes_at_that_stage(
    router,
    tmp_path,
    checkpoint,
    monkeypatch,
):
    monkeypatch.setenv("PNR_TELEOP_HANDBACK_AT", "press")  # "finish this for me" after Pick
    base, procs = start_stack(router, tmp_path, checkpoint, monkeypatch, operator=True)
    try:
        r = httpx.post(
            f"{base}/v1/recoveries",
            json={"robot_id": RID, "case": "fallen_bottle"},
            headers=AUTH,
            timeout=10,
        )
        rid = r.json()["id"]
        doc = wait_state(base, rid, ("resolved_by_operator", "failed", "succeeded"), 400)
    finally:
        for p in reversed(procs):
            stop(p)
    events = doc["events"]
    kinds = [e["kind"] for e in events]
    assert "handed_back" in kinds, kinds
    assert [h["stage"] for h in doc["handbacks"]] == ["press"]
    # the tiny policy failed Pick; the operator picked and handed back; the detectors then
    # watched the policy from Press (it fails there too) and the operator finished
    escalated = [e["stage"] for e in events if e["kind"] == "escalated" and e["stage"]]
    assert escalated == ["pick", "press"], kinds
    back = kinds.index("handed_back")
    started = [e["stage"] for e in events[back:] if e["kind"] == "stage_started"]
    assert started[0] == "press" and "pick" not in started
    assert doc["state"] == "resolved_by_operator", doc["reason"]
