"""Errors as RFC 9457 problem details (`application/problem+json`) for our FastAPI apps.

One shape for every 4xx/5xx a client can meet (a raised HTTPException, a request that
fails validation, a body over the limit), so a client reads `status`, `title` and
`detail` the same way everywhere; what it acts on rides along as extension members
(`known` cases, validation `errors`).
"""

from __future__ import annotations

from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from schemas.rest import Problem

MEDIA_TYPE = "application/problem+json"


def problem(
    status: int, detail: str, instance: str | None = None, headers: dict | None = None, **extra
) -> JSONResponse:
    body = Problem(
        title=HTTPStatus(status).phrase, status=status, detail=detail, instance=instance, **extra
    )
    return JSONResponse(
        jsonable_encoder(body, exclude_none=True),
        status_code=status,
        media_type=MEDIA_TYPE,
        headers=headers,
    )


def responses(*codes: int) -> dict:
    """OpenAPI `responses` for these status codes, each a problem+json body."""
    schema = Problem.model_json_schema()
    return {
        code: {
            "description": HTTPStatus(code).phrase,
            "content": {MEDIA_TYPE: {"schema": schema}},
        }
        for code in codes
    }


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    detail, extra = exc.detail, {}
    if isinstance(detail, dict):  # HTTPException(422, {"error": "...", "known": [...]})
        extra = {k: v for k, v in detail.items() if k != "error"}
        detail = detail.get("error", "")
    return problem(exc.status_code, str(detail), request.url.path, exc.headers, **extra)


async def _invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = jsonable_encoder(exc.errors(), exclude={"input", "ctx", "url"})
    first = errors[0] if errors else {}
    where = ".".join(str(p) for p in first.get("loc", ()))
    detail = f"{where}: {first.get('msg', 'invalid')}" if where else "invalid request"
    return problem(422, detail, request.url.path, errors=errors)


def install(app: FastAPI) -> None:
    """Answer every HTTP error of `app` with problem details."""
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _invalid_request)
