"""Supervisor REST API over a real Zenoh session: auth, validation, records, SSE, restart."""

from __future__ import annotations

import time

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

from services.fabric import ZenohSettings, declare_alive
from services.supervisor.app import create_app
from services.supervisor.core import Supervisor
from services.supervisor.settings import SupervisorSettings

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def make_supervisor(router: str, db) -> Supervisor:
    s = SupervisorSettings(db_path=db, zenoh=ZenohSettings(connect=[router]), policy_wait_s=1.5)
    sup = Supervisor(s)
    sup.start()
    return sup


@pytest.fixture
def api(router, tmp_path):
    sup = make_supervisor(router, tmp_path / "sup.sqlite")
    with TestClient(create_app(sup, TOKEN)) as client:
        yield client, sup
    sup.close()


def wait_state(client, rid: str, states: tuple[str, ...], timeout: float = 10.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        doc = client.get(f"/v1/recoveries/{rid}").json()
        if doc["state"] in states:
            return doc
        time.sleep(0.05)
    raise AssertionError(f"{rid} never reached {states}: {doc['state']}")


def test_mutations_need_the_token_and_cases_are_a_registry(api):
    client, _ = api
    body = {"robot_id": "ghost-01", "case": "fallen_bottle"}
    assert client.post("/v1/recoveries", json=body).status_code == 401
    bad = client.post("/v1/recoveries", json=body, headers={"Authorization": "Bearer nope"})
    assert bad.status_code == 401 and "invalid token" in bad.text
    r = client.post("/v1/recoveries", json={**body, "case": "spilled_milk"}, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"]["known"] == ["fallen_bottle"]
    r = client.post("/v1/recoveries", json={**body, "robot_id": "bad id!"}, headers=AUTH)
    assert r.status_code == 422
    r = client.post("/v1/recoveries", json={**body, "robot_id": "-x"}, headers=AUTH)
    assert r.status_code == 422 and "invalid id" in r.text  # the key rule, not a 500 later
    odd_header = {"Authorization": "Bearer tökén".encode()}
    odd = client.post("/v1/recoveries", json=body, headers=odd_header)
    assert odd.status_code == 401  # a non-ASCII token is just a wrong token
    assert client.get("/v1/recoveries").json() == []  # nothing was saved for any of these
    r = client.post("/v1/recoveries", json={**body, "from_stage": "juggle"}, headers=AUTH)
    assert r.status_code == 422 and "from_stage" in r.text  # press or place ("finish this")
    assert client.post("/v1/recoveries/nope/cancel", headers=AUTH).status_code == 404
    assert client.get("/v1/recoveries/nope").status_code == 404
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").status_code == 200
    assert "/v1/recoveries" in client.get("/openapi.json").json()["paths"]


def test_a_recovery_on_a_dead_robot_fails_with_the_reason(api):
    client, _ = api
    r = client.post(
        "/v1/recoveries", json={"robot_id": "ghost-01", "case": "fallen_bottle"}, headers=AUTH
    )
    assert r.status_code == 202
    rid = r.json()["id"]
    doc = wait_state(client, rid, ("failed",))
    assert doc["reason"] == "robot ghost-01 is not alive"
    assert doc["from_stage"] == "pick" and doc["handbacks"] == []
    kinds = [e["kind"] for e in doc["events"]]
    assert kinds == ["created", "finished"]
    stream = client.get(f"/v1/recoveries/{rid}/events")
    assert stream.status_code == 200 and stream.text.count("event: ") == 2
    assert "event: finished" in stream.text
    assert [d["id"] for d in client.get("/v1/recoveries").json()] == [rid]
    metrics = client.get("/metrics").text
    assert "pnr_recoveries_created_total 1.0" in metrics
    assert 'pnr_recoveries_finished_total{state="failed"} 1.0' in metrics


def test_one_active_recovery_per_robot_and_a_restart_interrupts_it(api, session, router, tmp_path):
    client, sup = api
    token = declare_alive(session, "sim_robot", "ghost-07")  # alive, but no policy server
    try:
        time.sleep(0.3)
        robots = {r["robot_id"]: r for r in client.get("/v1/robots").json()}
        assert robots["ghost-07"]["alive"]
        body = {"robot_id": "ghost-07", "case": "fallen_bottle", "checkpoint": "/x"}
        first = client.post("/v1/recoveries", json=body, headers=AUTH)
        assert first.status_code == 202
        again = client.post("/v1/recoveries", json=body, headers=AUTH)
        assert again.status_code == 409 and first.json()["id"] in again.text
        doc = wait_state(client, first.json()["id"], ("failed",))
        assert doc["reason"] == "no policy server is alive"
    finally:
        token.undeclare()
    # A record a crashed supervisor left running is marked interrupted on restart.
    doc = dict(doc, id="r-left-running", state="running")
    sup.store.save(doc)
    other = make_supervisor(router, tmp_path / "sup.sqlite")
    try:
        assert other.store.get("r-left-running")["state"] == "interrupted"
    finally:
        other.close()


def test_no_request_makes_a_server_error(api):
    """schemathesis: generated requests for every operation in the OpenAPI spec."""
    client, _ = api
    schema = schemathesis.openapi.from_asgi("/openapi.json", client.app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 9
    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
        def check(case):
            response = case.call(headers=AUTH)
            assert response.status_code < 500, (case.method, case.path, response.text)

        check()
