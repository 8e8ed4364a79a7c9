"""The REST API (FastAPI): recoveries, robots, health and metrics.

Every call but the health probes needs `Authorization: Bearer <token>` (the OpenAPI
`bearer` scheme): mutations the operator token (PNR_API_TOKEN), reads that one or the
read-only token for dashboards (PNR_API_READ_TOKEN); OpenAPI docs at /docs and
/openapi.json, read-only too. Errors are RFC 9457 problem details. Bodies over
`max_body_bytes` get 413 before anything reads them; event streams are capped and carry
ids, so a reconnecting client resumes with Last-Event-ID.
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import PlainTextResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.sse import EventSourceResponse, ServerSentEvent
from prometheus_client import generate_latest

from schemas.rest import RecoveryCreate, RecoveryRecord, RobotView
from services import problems
from services.supervisor.cases import CASES
from services.supervisor.core import Conflict, Supervisor

RETRY_MS = 2000  # an EventSource reconnects after this long, then resumes by Last-Event-ID
bearer_scheme = HTTPBearer(
    auto_error=False,  # our own 401 says which token is missing
    scheme_name="bearer",
    description="PNR_API_TOKEN (operator: everything) or PNR_API_READ_TOKEN (reads only)",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]
UNAUTHENTICATED = {"WWW-Authenticate": "Bearer"}  # RFC 6750


def get_supervisor(request: Request) -> Supervisor:
    return request.app.state.supervisor


def _bearer(creds: HTTPAuthorizationCredentials | None) -> bytes:
    if creds is None:
        raise HTTPException(
            401, "missing bearer token (Authorization: Bearer <PNR_API_TOKEN>)", UNAUTHENTICATED
        )
    return creds.credentials.strip().encode("utf-8", "surrogateescape")


def require_token(request: Request, creds: Credentials) -> None:
    """The operator token: for calls that change something."""
    if not secrets.compare_digest(_bearer(creds), request.app.state.token.encode()):
        raise HTTPException(401, "invalid token", UNAUTHENTICATED)  # bytes: any value compares


def require_reader(request: Request, creds: Credentials) -> None:
    """The operator token or the read-only one: for calls that only look."""
    given = _bearer(creds)
    tokens = [request.app.state.token, request.app.state.read_token]
    if not any(t and secrets.compare_digest(given, t.encode()) for t in tokens):
        raise HTTPException(401, "invalid token", UNAUTHENTICATED)


Sup = Annotated[Supervisor, Depends(get_supervisor)]
READ = [Depends(require_reader)]
recoveries = APIRouter(
    prefix="/v1/recoveries", tags=["recoveries"], responses=problems.responses(422)
)  # every route takes a parameter: bad ones are problem details
robots = APIRouter(prefix="/v1/robots", tags=["robots"], dependencies=READ)
health = APIRouter(tags=["health"])  # probes: no token, nothing to read
metrics_router = APIRouter(tags=["health"], dependencies=READ)
docs = APIRouter(tags=["docs"], dependencies=READ, include_in_schema=False)
UNAUTHORIZED = problems.responses(401)
NOT_FOUND = problems.responses(404)


@recoveries.post(
    "",
    status_code=202,
    response_model=RecoveryRecord,
    dependencies=[Depends(require_token)],
    responses=problems.responses(401, 409, 422),
)
def create_recovery(body: RecoveryCreate, sup: Sup) -> RecoveryRecord:
    """Start a recovery on a robot; it runs in the background (poll it or stream its events)."""
    if body.case not in CASES:
        raise HTTPException(422, {"error": f"unknown case {body.case!r}", "known": sorted(CASES)})
    try:
        return sup.create(body.robot_id, body.case, body.checkpoint, body.from_stage)
    except Conflict as err:
        raise HTTPException(409, str(err)) from None


@recoveries.get(
    "",
    response_model=list[RecoveryRecord],
    dependencies=READ,
    responses=problems.responses(401, 422),
)
def list_recoveries(
    sup: Sup, robot_id: str | None = None, limit: int = 100
) -> list[RecoveryRecord]:
    if not 1 <= limit <= 1000:
        raise HTTPException(422, "limit must be within 1..1000")
    return sup.store.list(robot_id, limit)


@recoveries.get(
    "/{recovery_id}",
    response_model=RecoveryRecord,
    dependencies=READ,
    responses={**NOT_FOUND, **UNAUTHORIZED},
)
def get_recovery(recovery_id: str, sup: Sup) -> RecoveryRecord:
    rec = sup.store.get(recovery_id)
    if rec is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    return rec


@recoveries.post(
    "/{recovery_id}/cancel",
    response_model=RecoveryRecord,
    dependencies=[Depends(require_token)],
    responses={**NOT_FOUND, **UNAUTHORIZED},
)
def cancel_recovery(recovery_id: str, sup: Sup) -> RecoveryRecord:
    rec = sup.cancel(recovery_id)
    if rec is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    return rec


async def event_stream_slot(
    recovery_id: str,
    sup: Sup,
    request: Request,
    last_event_id: Annotated[str | None, Header()] = None,
) -> AsyncIterator[int]:
    """One of the app's capped event-stream slots, held for the response's life; yields the
    index of the first event to send (after Last-Event-ID when a client resumes)."""
    if sup.store.get(recovery_id) is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    first = 0
    if last_event_id is not None:
        if not (last_event_id.isascii() and last_event_id.isdigit()) or len(last_event_id) > 9:
            raise HTTPException(400, f"Last-Event-ID is not an event id: {last_event_id!r}")
        first = int(last_event_id) + 1
    state = request.app.state
    if state.streams >= sup.s.max_event_streams:
        raise HTTPException(503, f"{state.streams} event streams open (the limit); retry later")
    state.streams += 1
    try:
        yield first
    finally:
        state.streams -= 1


@recoveries.get(
    "/{recovery_id}/events",
    response_class=EventSourceResponse,
    dependencies=READ,
    responses={**NOT_FOUND, **problems.responses(400, 401, 503)},
)
async def recovery_events(
    recovery_id: str, sup: Sup, first: Annotated[int, Depends(event_stream_slot)]
) -> AsyncIterator[ServerSentEvent]:
    """Server-sent events: every RecoveryEvent so far (from after Last-Event-ID when given),
    then live ones until the recovery ends. An event's id is its place in the recovery's
    event list; FastAPI sends a keepalive comment when nothing happened for 15 s
    (proxies drop silent streams)."""
    sent = first
    while True:
        rec = sup.store.get(recovery_id)
        if rec is None:
            return
        for i in range(sent, len(rec.events)):
            ev = rec.events[i]
            yield ServerSentEvent(
                data=ev.model_dump(mode="json"), event=ev.kind.value, id=str(i), retry=RETRY_MS
            )
        sent = max(sent, len(rec.events))
        if rec.state.terminal:
            return
        await asyncio.sleep(0.1)


@robots.get("", response_model=list[RobotView])
def list_robots(sup: Sup) -> list[RobotView]:
    return sup.robots()


@health.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


@health.get("/readyz", responses=problems.responses(503))
def readyz(sup: Sup) -> dict:
    try:
        sup.store.list(limit=1)
    except Exception as err:  # noqa: BLE001
        raise HTTPException(503, f"store unavailable: {err}") from None
    return {"status": "ready", "policy_server": sup.policy_server_alive()}


@metrics_router.get("/metrics", response_class=PlainTextResponse, responses=UNAUTHORIZED)
def metrics(sup: Sup) -> PlainTextResponse:
    return PlainTextResponse(generate_latest(sup.registry).decode(), media_type="text/plain")


@docs.get("/openapi.json")
def openapi(request: Request) -> dict:
    return request.app.openapi()


@docs.get("/docs")
def swagger(request: Request):
    return get_swagger_ui_html(openapi_url="/openapi.json", title=request.app.title)


class BodyLimit:
    """ASGI middleware: a request body larger than `max_bytes` gets 413 before the app or
    its token check sees the request. A declared Content-Length is judged at once; any
    other body is read up to the limit here, then handed on as it came."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_bytes):
            return await self._refuse(send)
        body, more = b"", True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            if len(body) > self.max_bytes:
                return await self._refuse(send)
            more = message.get("more_body", False)
        handed = False

        async def replay():
            nonlocal handed
            if handed:
                return await receive()  # what comes next: a disconnect
            handed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    async def _refuse(self, send) -> None:
        response = problems.problem(413, f"request body over {self.max_bytes} bytes")
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": response.raw_headers,
            }
        )
        await send({"type": "http.response.body", "body": response.body})


def create_app(sup: Supervisor, token: str, read_token: str | None = None) -> FastAPI:
    app = FastAPI(
        title="PnR supervisor",
        version="1",
        description="Triggers Pick-and-Reorient recoveries, watches their stages, hands over "
        "to a human when a stage fails.",
        docs_url=None,
        redoc_url=None,
        openapi_url=None,  # served by `docs`, behind a token
    )
    app.state.supervisor = sup
    app.state.token = token
    app.state.read_token = read_token
    app.state.streams = 0
    for router in (recoveries, robots, health, metrics_router, docs):
        app.include_router(router)
    app.add_middleware(BodyLimit, max_bytes=sup.s.max_body_bytes)
    problems.install(app)
    return app
