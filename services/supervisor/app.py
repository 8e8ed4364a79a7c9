"""The REST API (FastAPI): recoveries, robots, health and metrics.

Mutating calls need `Authorization: Bearer <token>`; OpenAPI docs at /docs.
"""

from __future__ import annotations

import asyncio
import json
import secrets
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request
from fastapi.responses import PlainTextResponse, StreamingResponse
from prometheus_client import generate_latest

from schemas.rest import ErrorBody, Recovery, RecoveryCreate, RobotView
from services.supervisor.cases import CASES
from services.supervisor.core import Conflict, Supervisor
from services.supervisor.recovery import TERMINAL

NOT_FOUND = {404: {"model": ErrorBody}}


def get_supervisor(request: Request) -> Supervisor:
    return request.app.state.supervisor


def require_token(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    token = request.app.state.token
    if authorization is None or not authorization.startswith("Bearer "):
        raise HTTPException(401, "missing bearer token (Authorization: Bearer <PNR_API_TOKEN>)")
    given = authorization.removeprefix("Bearer ").strip().encode("utf-8", "surrogateescape")
    if not secrets.compare_digest(given, token.encode()):  # bytes: any header compares
        raise HTTPException(401, "invalid token")


Sup = Annotated[Supervisor, Depends(get_supervisor)]
recoveries = APIRouter(prefix="/v1/recoveries", tags=["recoveries"])
robots = APIRouter(prefix="/v1/robots", tags=["robots"])
health = APIRouter(tags=["health"])


@recoveries.post(
    "",
    status_code=202,
    response_model=Recovery,
    dependencies=[Depends(require_token)],
    responses={401: {"model": ErrorBody}, 409: {"model": ErrorBody}, 422: {"model": ErrorBody}},
)
def create_recovery(body: RecoveryCreate, sup: Sup) -> dict:
    """Start a recovery on a robot; it runs in the background (poll it or stream its events)."""
    if body.case not in CASES:
        raise HTTPException(422, {"error": f"unknown case {body.case!r}", "known": sorted(CASES)})
    try:
        return sup.create(body.robot_id, body.case, body.checkpoint, body.from_stage)
    except Conflict as err:
        raise HTTPException(409, str(err)) from None


@recoveries.get("", response_model=list[Recovery])
def list_recoveries(sup: Sup, robot_id: str | None = None, limit: int = 100) -> list[dict]:
    if not 1 <= limit <= 1000:
        raise HTTPException(422, "limit must be within 1..1000")
    return sup.store.list(robot_id, limit)


@recoveries.get("/{recovery_id}", response_model=Recovery, responses=NOT_FOUND)
def get_recovery(recovery_id: str, sup: Sup) -> dict:
    doc = sup.store.get(recovery_id)
    if doc is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    return doc


@recoveries.post(
    "/{recovery_id}/cancel",
    response_model=Recovery,
    dependencies=[Depends(require_token)],
    responses={**NOT_FOUND, 401: {"model": ErrorBody}},
)
def cancel_recovery(recovery_id: str, sup: Sup) -> dict:
    doc = sup.cancel(recovery_id)
    if doc is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    return doc


@recoveries.get("/{recovery_id}/events", responses=NOT_FOUND)
async def recovery_events(recovery_id: str, sup: Sup) -> StreamingResponse:
    """Server-sent events: every RecoveryEvent so far, then live ones until it ends."""
    if sup.store.get(recovery_id) is None:
        raise HTTPException(404, f"no recovery {recovery_id}")

    async def stream():
        sent = 0
        while True:
            doc = sup.store.get(recovery_id)
            if doc is None:
                return
            for ev in doc["events"][sent:]:
                yield f"event: {ev['kind']}\ndata: {json.dumps(ev)}\n\n"
            sent = len(doc["events"])
            if doc["state"] in TERMINAL and sent == len(doc["events"]):
                return
            await asyncio.sleep(0.1)

    return StreamingResponse(stream(), media_type="text/event-stream")


@robots.get("", response_model=list[RobotView])
def list_robots(sup: Sup) -> list[dict]:
    return sup.robots()


@health.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


@health.get("/readyz", responses={503: {"model": ErrorBody}})
def readyz(sup: Sup) -> dict:
    try:
        sup.store.list(limit=1)
    except Exception as err:  # noqa: BLE001
        raise HTTPException(503, f"store unavailable: {err}") from None
    return {"status": "ready", "policy_server": sup.policy_server_alive()}


@health.get("/metrics", response_class=PlainTextResponse)
def metrics(sup: Sup) -> PlainTextResponse:
    sup.update_stream_metrics()
    return PlainTextResponse(generate_latest(sup.registry).decode(), media_type="text/plain")


def create_app(sup: Supervisor, token: str) -> FastAPI:
    app = FastAPI(
        title="PnR supervisor",
        version="1",
        description="Triggers Pick-and-Reorient recoveries, watches their stages, hands over "
        "to a human when a stage fails.",
    )
    app.state.supervisor = sup
    app.state.token = token
    for router in (recoveries, robots, health):
        app.include_router(router)
    return app
