"""The REST API (FastAPI): recoveries, robots, health and metrics.

Every call but the health probes needs `Authorization: Bearer <token>`: mutations the
operator token (PNR_API_TOKEN), reads that one or the read-only token for dashboards
(PNR_API_READ_TOKEN); OpenAPI docs at /docs and /openapi.json, read-only too. Bodies
over `max_body_bytes` get 413 before anything reads them; event streams are capped.
"""

from __future__ import annotations

import asyncio
import json
import secrets
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import PlainTextResponse, StreamingResponse
from prometheus_client import generate_latest

from schemas.rest import ErrorBody, Recovery, RecoveryCreate, RobotView
from services.supervisor.cases import CASES
from services.supervisor.core import Conflict, Supervisor
from services.supervisor.recovery import TERMINAL

NOT_FOUND = {404: {"model": ErrorBody}}


def get_supervisor(request: Request) -> Supervisor:
    return request.app.state.supervisor


def _bearer(authorization: str | None) -> bytes:
    if authorization is None or not authorization.startswith("Bearer "):
        raise HTTPException(401, "missing bearer token (Authorization: Bearer <PNR_API_TOKEN>)")
    return authorization.removeprefix("Bearer ").strip().encode("utf-8", "surrogateescape")


def require_token(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """The operator token: for calls that change something."""
    if not secrets.compare_digest(_bearer(authorization), request.app.state.token.encode()):
        raise HTTPException(401, "invalid token")  # bytes: any header value compares


def require_reader(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
    """The operator token or the read-only one: for calls that only look."""
    given = _bearer(authorization)
    tokens = [request.app.state.token, request.app.state.read_token]
    if not any(t and secrets.compare_digest(given, t.encode()) for t in tokens):
        raise HTTPException(401, "invalid token")


Sup = Annotated[Supervisor, Depends(get_supervisor)]
READ = [Depends(require_reader)]
recoveries = APIRouter(prefix="/v1/recoveries", tags=["recoveries"])
robots = APIRouter(prefix="/v1/robots", tags=["robots"], dependencies=READ)
health = APIRouter(tags=["health"])  # probes: no token, nothing to read
metrics_router = APIRouter(tags=["health"], dependencies=READ)
docs = APIRouter(tags=["docs"], dependencies=READ, include_in_schema=False)
UNAUTHORIZED = {401: {"model": ErrorBody}}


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


@recoveries.get("", response_model=list[Recovery], dependencies=READ, responses=UNAUTHORIZED)
def list_recoveries(sup: Sup, robot_id: str | None = None, limit: int = 100) -> list[dict]:
    if not 1 <= limit <= 1000:
        raise HTTPException(422, "limit must be within 1..1000")
    return sup.store.list(robot_id, limit)


@recoveries.get(
    "/{recovery_id}",
    response_model=Recovery,
    dependencies=READ,
    responses={**NOT_FOUND, **UNAUTHORIZED},
)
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


@recoveries.get(
    "/{recovery_id}/events",
    dependencies=READ,
    responses={**NOT_FOUND, **UNAUTHORIZED, 503: {"model": ErrorBody}},
)
async def recovery_events(recovery_id: str, sup: Sup, request: Request) -> StreamingResponse:
    """Server-sent events: every RecoveryEvent so far, then live ones until it ends, with
    a keepalive comment when nothing happened for a while (proxies drop silent streams)."""
    if sup.store.get(recovery_id) is None:
        raise HTTPException(404, f"no recovery {recovery_id}")
    state = request.app.state
    if state.streams >= sup.s.max_event_streams:
        raise HTTPException(503, f"{state.streams} event streams open (the limit); retry later")

    async def stream():
        sent, quiet = 0, 0.0
        while True:
            doc = sup.store.get(recovery_id)
            if doc is None:
                return
            for ev in doc["events"][sent:]:
                yield f"event: {ev['kind']}\ndata: {json.dumps(ev)}\n\n"
                quiet = 0.0
            sent = len(doc["events"])
            if doc["state"] in TERMINAL and sent == len(doc["events"]):
                return
            if quiet >= sup.s.sse_keepalive_s:
                yield ": keepalive\n\n"
                quiet = 0.0
            await asyncio.sleep(0.1)
            quiet += 0.1

    return CountedStream(state, stream(), media_type="text/event-stream")


class CountedStream(StreamingResponse):
    """A streaming response that holds one of the app's event-stream slots while it is
    being sent: until it ends or the client goes away."""

    def __init__(self, state, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._state = state
        state.streams += 1

    async def __call__(self, scope, receive, send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self._state.streams -= 1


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


@metrics_router.get("/metrics", response_class=PlainTextResponse, responses=UNAUTHORIZED)
def metrics(sup: Sup) -> PlainTextResponse:
    sup.update_stream_metrics()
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
        body = json.dumps({"detail": f"request body over {self.max_bytes} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [(b"content-type", b"application/json")],
            }
        )
        await send({"type": "http.response.body", "body": body})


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
    return app
