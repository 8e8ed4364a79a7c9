"""Supervisor REST API over a real Zenoh session: auth, validation, records, SSE, restart."""

from __future__ import annotations

import time

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas.rest import RecoveryRecord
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
        doc = client.get(f"/v1/recoveries/{rid}", headers=AUTH).json()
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
    assert bad.headers["www-authenticate"] == "Bearer"  # RFC 6750
    lower = {"Authorization": f"bearer {TOKEN}"}  # schemes are case-insensitive (RFC 9110)
    assert client.get("/v1/recoveries", headers=lower).status_code == 200
    r = client.post("/v1/recoveries", json={**body, "case": "spilled_milk"}, headers=AUTH)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    problem = r.json()  # RFC 9457, with what a client acts on as an extension member
    assert problem["status"] == 422 and problem["title"].startswith("Unprocessable")
    assert problem["detail"] == "unknown case 'spilled_milk'" and problem["type"] == "about:blank"
    assert problem["known"] == ["fallen_bottle"] and problem["instance"] == "/v1/recoveries"
    r = client.post("/v1/recoveries", json={**body, "robot_id": "bad id!"}, headers=AUTH)
    assert r.status_code == 422
    r = client.post("/v1/recoveries", json={**body, "robot_id": "-x"}, headers=AUTH)
    assert r.status_code == 422 and "invalid id" in r.text  # the key rule, not a 500 later
    assert r.json()["detail"].startswith("body.robot_id: ")  # where, then why
    assert r.json()["errors"][0]["loc"] == ["body", "robot_id"]
    odd_header = {"Authorization": "Bearer tökén".encode()}
    odd = client.post("/v1/recoveries", json=body, headers=odd_header)
    assert odd.status_code == 401  # a non-ASCII token is just a wrong token
    assert client.get("/v1/recoveries", headers=AUTH).json() == []  # nothing saved for these
    r = client.post("/v1/recoveries", json={**body, "from_stage": "juggle"}, headers=AUTH)
    assert r.status_code == 422 and "from_stage" in r.text  # press or place ("finish this")
    assert client.post("/v1/recoveries/nope/cancel", headers=AUTH).status_code == 404
    assert client.get("/v1/recoveries/nope", headers=AUTH).status_code == 404
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").status_code == 200
    spec = client.get("/openapi.json", headers=AUTH).json()
    assert "/v1/recoveries" in spec["paths"]
    assert spec["components"]["securitySchemes"]["bearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": spec["components"]["securitySchemes"]["bearer"]["description"],
    }
    create = spec["paths"]["/v1/recoveries"]["post"]
    assert create["security"] == [{"bearer": []}]
    assert "application/problem+json" in create["responses"]["409"]["content"]
    assert "HTTPValidationError" not in str(spec)  # 422s are problem details too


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
    stream = client.get(f"/v1/recoveries/{rid}/events", headers=AUTH)
    assert stream.status_code == 200 and stream.text.count("event: ") == 2
    assert (
        "event: finished" in stream.text and "id: 0\n" in stream.text and "id: 1\n" in stream.text
    )
    # a reconnecting EventSource sends the last id it saw and gets only what came after
    resumed = client.get(
        f"/v1/recoveries/{rid}/events", headers={**AUTH, "Last-Event-ID": "0"}
    ).text
    assert resumed.count("event: ") == 1 and "event: finished" in resumed and "id: 1\n" in resumed
    odd = client.get(f"/v1/recoveries/{rid}/events", headers={**AUTH, "Last-Event-ID": "x"})
    assert odd.status_code == 400 and "Last-Event-ID" in odd.json()["detail"]
    assert [d["id"] for d in client.get("/v1/recoveries", headers=AUTH).json()] == [rid]
    metrics = client.get("/metrics", headers=AUTH).text
    assert "pnr_recoveries_created_total 1.0" in metrics
    assert 'pnr_recoveries_finished_total{state="failed"} 1.0' in metrics
    assert 'pnr_recovery_duration_seconds_count{state="failed"} 1.0' in metrics
    assert "_created" not in metrics.replace("pnr_recoveries_created_total", "")  # no timestamps
    assert 'pnr_rejected_messages_total{key="robot/*/status"} 0.0' in metrics  # a counter


def test_reads_need_a_token_bodies_are_capped_and_so_are_event_streams(router, session, tmp_path):
    s = SupervisorSettings(
        db_path=tmp_path / "s.sqlite",
        zenoh=ZenohSettings(connect=[router]),
        policy_wait_s=4.0,
        max_event_streams=2,
    )
    sup = Supervisor(s)
    sup.start()
    alive = declare_alive(session, "sim_robot", "ghost-03")  # alive, no policy server: waits
    read = {"Authorization": "Bearer read-only"}
    try:
        with TestClient(create_app(sup, TOKEN, read_token="read-only")) as client:
            for path in ("/v1/recoveries", "/v1/robots", "/metrics", "/openapi.json", "/docs"):
                assert client.get(path).status_code == 401, path
                assert client.get(path, headers=read).status_code == 200, path
            assert client.get("/healthz").status_code == 200  # probes stay open
            body = {"robot_id": "ghost-03", "case": "fallen_bottle", "checkpoint": "/x"}
            assert client.post("/v1/recoveries", json=body, headers=read).status_code == 401
            huge = b'{"robot_id": "' + b"x" * (30 * 1024 * 1024) + b'"}'
            r = client.post(
                "/v1/recoveries", content=huge, headers={"Content-Type": "application/json"}
            )
            assert r.status_code == 413  # before the token is even looked at
            assert r.headers["content-type"] == "application/problem+json"
            assert r.json()["status"] == 413 and "over" in r.json()["detail"]
            chunked = client.post(
                "/v1/recoveries",
                content=iter([b"{" + b" " * 40_000] * 3),  # no Content-Length: counted
                headers={**AUTH, "Content-Type": "application/json"},
            )
            assert chunked.status_code == 413
            time.sleep(0.3)
            rid = client.post("/v1/recoveries", json=body, headers=AUTH).json()["id"]
            url = f"/v1/recoveries/{rid}/events"
            with (
                client.stream("GET", url, headers=read) as one,
                client.stream("GET", url, headers=read) as two,
            ):
                assert one.status_code == two.status_code == 200
                third = client.get(url, headers=read)
                assert third.status_code == 503 and "limit" in third.text
                assert client.get("/v1/robots", headers=read).status_code == 200  # still serving
            end = time.monotonic() + 10  # a slot is given back when its stream ends
            while client.app.state.streams and time.monotonic() < end:
                time.sleep(0.05)
            assert client.get(url, headers=read).status_code == 200  # freed again
    finally:
        alive.undeclare()
        sup.close()


def test_one_active_recovery_per_robot_and_a_restart_interrupts_it(api, session, router, tmp_path):
    client, sup = api
    token = declare_alive(session, "sim_robot", "ghost-07")  # alive, but no policy server
    try:
        time.sleep(0.3)
        robots = {r["robot_id"]: r for r in client.get("/v1/robots", headers=AUTH).json()}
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
    sup.store.save(RecoveryRecord.model_validate(dict(doc, id="r-left-running", state="running")))
    other = make_supervisor(router, tmp_path / "sup.sqlite")
    try:
        assert other.store.get("r-left-running").state == "interrupted"
    finally:
        other.close()


def test_a_stuck_record_can_be_cancelled_and_frees_its_robot(api):
    client, sup = api
    stuck = {"id": "r-stuck", "robot_id": "ghost-05", "case": "fallen_bottle", "state": "pending",
             "checkpoint": None, "created_ns": 1, "updated_ns": 1, "reason": None,
             "stages": {}, "escalation": None, "events": []}  # fmt: skip
    sup.store.save(
        RecoveryRecord.model_validate(stuck)
    )  # as a crash between saving and starting would leave it
    body = {"robot_id": "ghost-05", "case": "fallen_bottle"}
    assert client.post("/v1/recoveries", json=body, headers=AUTH).status_code == 409
    doc = client.post("/v1/recoveries/r-stuck/cancel", headers=AUTH).json()
    assert doc["state"] == "cancelled" and "no run" in doc["reason"]
    assert client.post("/v1/recoveries", json=body, headers=AUTH).status_code == 202


def test_no_request_makes_a_server_error(api):
    """schemathesis: generated requests for every operation in the OpenAPI spec."""
    client, _ = api
    schema = schemathesis.openapi.from_dict(client.app.openapi())
    schema.app = client.app
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 9
    for op in operations:

        @given(case=op.as_strategy(), auth=st.sampled_from(ODD_AUTH))
        @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
        def check(case, auth):
            response = case.call(headers=auth)
            assert response.status_code < 500, (case.method, case.path, auth, response.text)
            if auth is not AUTH and case.path not in ("/healthz", "/readyz"):
                assert response.status_code in (401, 404, 405, 413, 422), response.status_code

        check()


# the good token, and headers a client, a proxy or an attacker might send instead
ODD_AUTH = [
    AUTH,
    {"Authorization": "Bearer"},
    {"Authorization": "Basic dXNlcjpwYXNz"},
    {"Authorization": f"Bearer {TOKEN} extra"},
    {"Authorization": "Bearer " + "x" * 5000},
    {"Authorization": "Bearer \t\t"},
    {},
]  # (the scheme is case-insensitive, RFC 9110: `bearer TOKEN` is the good token too;
#    non-ASCII tokens: test_mutations_need_the_token..., sent as bytes)


def test_stage_durations_are_histograms_on_the_robots_clock(api):
    from schemas import Stage
    from services.stages import StageEvent

    client, sup = api
    doc = {"id": "r-timed", "robot_id": "ghost-06", "case": "fallen_bottle", "state": "running",
           "checkpoint": None, "created_ns": 1, "updated_ns": 1, "reason": None,
           "stages": {"pick": {}}, "escalation": None, "events": []}  # fmt: skip
    rec = RecoveryRecord.model_validate(doc)
    sup.store.save(rec)
    sup.journal.stage_event(rec, StageEvent("started", Stage.PICK, t=10.0))
    sup.journal.stage_event(
        rec, StageEvent("confirmed", Stage.PICK, t=14.0, at=13.5)
    )  # decided later
    metrics = client.get("/metrics", headers=AUTH).text
    assert 'pnr_stage_duration_seconds_count{stage="pick"} 1.0' in metrics
    assert 'pnr_stage_duration_seconds_sum{stage="pick"} 3.5' in metrics  # when it happened
    assert 'pnr_stage_duration_seconds_bucket{le="2.0",stage="pick"} 0.0' in metrics
