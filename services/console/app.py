"""The console's web side (FastAPI): the page, a login check, and one WebSocket per
browser and robot.

Operators log in with their name and token (from `deploy secrets --operator NAME`); the
token goes with every request (`Authorization: Bearer NAME:TOKEN`, or `?auth=NAME:TOKEN`
on the WebSocket, which browsers cannot give headers). On /ws/{rid} the server sends
JSON events and binary camera frames (1 byte camera, 8 bytes stamp_ns big-endian, the
JPEG); the browser sends JSON commands: vr, accept, finish, handback, start, stop, mark.
A refused command is answered {"type": "refused", "reason": ...} and moves nothing.
"""

from __future__ import annotations

import asyncio
import json
import secrets
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request, WebSocket
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocketDisconnect

from schemas import Outcome, Stage
from services import problems
from services.console.hub import Refused, RobotDesk, Viewer

STATIC = Path(__file__).parent / "static"
MAX_MESSAGE = 16 * 1024  # a browser's command is a few hundred bytes


def check_operator(tokens: dict[str, str], credential: str | None) -> str | None:
    """The operator a NAME:TOKEN credential names, if its token is right."""
    if not credential:
        return None
    name, _, token = credential.partition(":")
    want = tokens.get(name)
    given = token.encode("utf-8", "surrogateescape")
    if want is None or not secrets.compare_digest(given, want.encode()):
        return None
    return name


def operator(request: Request, authorization: Annotated[str | None, Header()] = None) -> str:
    cred = (authorization or "").removeprefix("Bearer ").strip()
    name = check_operator(request.app.state.tokens, cred)
    if name is None:
        raise HTTPException(
            401, "log in: Authorization: Bearer NAME:TOKEN", {"WWW-Authenticate": "Bearer"}
        )
    return name


api = APIRouter(prefix="/api")


@api.get("/whoami")
def whoami(request: Request, name: Annotated[str, Depends(operator)]) -> dict:
    desks: dict[str, RobotDesk] = request.app.state.desks
    return {"operator": name, "robots": sorted(desks)}


@api.get("/robots")
def robots(request: Request, _name: Annotated[str, Depends(operator)]) -> list[dict]:
    desks: dict[str, RobotDesk] = request.app.state.desks
    return [
        {"robot_id": rid, **d.control_doc(), "viewers": len(d.viewers),
         "handover": d.handover.handover_id if d.handover else None}
        for rid, d in sorted(desks.items())
    ]  # fmt: skip


def _command(desk: RobotDesk, v: Viewer, msg: dict) -> None:
    kind = msg.get("type")
    if kind == "vr":
        desk.vr(v, msg)
    elif kind == "accept":
        desk.accept(v, str(msg.get("handover_id")))
    elif kind == "finish":
        desk.finish(v, _enum(Outcome, msg.get("outcome")))
    elif kind == "handback":
        desk.handback(v, _enum(Stage, msg.get("stage")))
    elif kind == "start":
        desk.start_session(v)
    elif kind == "stop":
        desk.stop_session(v, _enum(Outcome, msg.get("outcome")))
    elif kind == "mark":
        desk.mark(v)
    else:
        raise Refused(f"unknown command {kind!r}")


def _enum(cls, value):
    try:
        return cls(value)
    except ValueError:
        raise Refused(f"{value!r} is not one of {[e.value for e in cls]}") from None


async def _sender(ws: WebSocket, v: Viewer) -> None:
    while True:
        await v.wake.wait()
        v.wake.clear()
        while not v.events.empty():
            await ws.send_text(json.dumps(v.events.get_nowait()))
        frames, v.frames = v.frames, {}
        for blob in frames.values():
            await ws.send_bytes(blob)


async def robot_socket(ws: WebSocket, rid: str) -> None:
    name = check_operator(ws.app.state.tokens, ws.query_params.get("auth"))
    desk: RobotDesk | None = ws.app.state.desks.get(rid)
    if name is None or desk is None:
        await ws.close(code=4401 if name is None else 4404,
                       reason="log in first" if name is None else f"no robot {rid}")  # fmt: skip
        return
    await ws.accept()
    viewer = Viewer(name, asyncio.get_running_loop())
    try:
        desk.add_viewer(viewer)
    except Refused as err:
        await ws.close(code=4429, reason=str(err))
        return
    viewer.push({"type": "hello", "operator": name, "robot_id": rid})
    sender = asyncio.create_task(_sender(ws, viewer))
    try:
        while True:
            text = await ws.receive_text()
            msg = None
            try:
                if len(text) > MAX_MESSAGE:
                    raise Refused(f"message of {len(text)} bytes (limit {MAX_MESSAGE})")
                msg = json.loads(text)
                if not isinstance(msg, dict):
                    raise Refused("a command is a JSON object")
                await asyncio.to_thread(_command, desk, viewer, msg)
            except (Refused, json.JSONDecodeError) as err:
                kind = msg.get("type") if isinstance(msg, dict) else None
                viewer.push({"type": "refused", "reason": str(err), "command": kind})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        sender.cancel()
        await asyncio.to_thread(desk.remove_viewer, viewer)


def make_app(desks: dict[str, RobotDesk], tokens: dict[str, str]) -> FastAPI:
    app = FastAPI(title="PnR operator console", docs_url=None, redoc_url=None)
    app.state.desks, app.state.tokens = desks, tokens
    app.include_router(api)
    app.add_api_websocket_route("/ws/{rid}", robot_socket)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    problems.install(app)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/healthz", include_in_schema=False)
    def healthz() -> dict:
        return {"status": "ok"}

    return app
