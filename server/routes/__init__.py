"""HTTP routers, one per resource, and the error bodies they share.

`install` adds every dashboard router to an app and makes every error a JSON ``detail``:
a string, or for a refused change ``{"message", "problems": [{field, value, bound, message}]}``;
a store or disk that cannot be written is a 503 saying to free space, never a 500.
Every response carries security headers: a Content-Security-Policy (own scripts only, the
3D view's origin as the one frame source, never framed itself), nosniff, no referrer, and
``Cache-Control: no-store`` on ``/api``.
"""

from __future__ import annotations

import errno
import sqlite3
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi import status as http_status  # `status` here is the submodule routes.status once imported
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

import web as web_pkg

from .. import stream
from . import audit, auth, docs, estop, gains, mode, normative, tare, users, view
from .commands import jsonable, plain_message

#: The browser UI (package data of `web`).
WEB_DIR = Path(web_pkg.__file__).parent

ROUTERS = (auth.router, users.router, gains.router, mode.router, estop.router, tare.router, audit.router,
           stream.router, view.router, normative.router, docs.router)


def _problem(err: dict) -> dict:
    loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "header")]
    ctx = err.get("ctx") or {}
    bound = next((f"{op} {ctx[k]}" for k, op in (("ge", ">="), ("le", "<="), ("gt", ">"), ("lt", "<"),
                                                    ("min_length", "length >="), ("max_length", "length <="))
                  if k in ctx), None)
    field = ".".join(loc) or "(body)"
    value = jsonable(err.get("input")) if loc else None
    return {"field": field, "value": value, "bound": bound,
            "message": plain_message(field, bound, value) or err.get("msg", "invalid")}


_FREE_SPACE = "free space on the data disk (see the disk figures in /api/status) and try again"


async def _store_unavailable(request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
    """A store that cannot be written (a full disk, a locked file) is a 503 saying so, not a 500."""
    return JSONResponse({"detail": f"the session store could not be written ({exc}), nothing was changed: "
                                   f"{_FREE_SPACE}"}, status_code=http_status.HTTP_503_SERVICE_UNAVAILABLE)


async def _disk_error(request: Request, exc: OSError) -> JSONResponse:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return JSONResponse({"detail": f"the data disk is full ({exc.strerror}): {_FREE_SPACE}"},
                            status_code=http_status.HTTP_503_SERVICE_UNAVAILABLE)
    raise exc


async def _malformed(request: Request, exc: RequestValidationError) -> JSONResponse:
    problems = [_problem(e) for e in exc.errors()]
    return JSONResponse({"detail": {"message": "malformed request, nothing applied", "problems": problems}},
                        status_code=http_status.HTTP_422_UNPROCESSABLE_CONTENT)


def _csp(request: Request) -> str:
    host = request.url.hostname or "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    scene = getattr(request.app.state, "leg_scene", None)
    frame = f"http://{host}:{scene.port}" if scene is not None else "'none'"
    script = "'self' 'unsafe-inline'" if request.url.path == "/docs" else "'self'"  # swagger's inline start-up
    return (f"default-src 'self'; script-src {script}; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
            f"connect-src 'self' ws://{request.url.netloc} wss://{request.url.netloc}; frame-src {frame}; "
            "frame-ancestors 'none'; base-uri 'none'; form-action 'self'")


async def _security_headers(request: Request, call_next):
    response = await call_next(request)
    h = response.headers
    h.setdefault("X-Content-Type-Options", "nosniff")
    h.setdefault("X-Frame-Options", "DENY")
    h.setdefault("Referrer-Policy", "no-referrer")
    h.setdefault("Content-Security-Policy", _csp(request))
    if request.url.path.startswith("/api"):
        h.setdefault("Cache-Control", "no-store")
    return response


#: The body of every 422 as the routes really send it (`_malformed`, `commands.refused_422`); it
#: replaces FastAPI's default ``HTTPValidationError`` in the OpenAPI, which every 422 refers to.
REFUSAL_SCHEMA = {
    "title": "Refusal", "type": "object", "required": ["detail"],
    "properties": {"detail": {
        "type": "object", "required": ["message", "problems"],
        "properties": {
            "message": {"type": "string"},
            "problems": {"type": "array", "items": {
                "type": "object", "required": ["field", "message"],
                "properties": {"field": {"type": "string"}, "value": {}, "bound": {"type": ["string", "null"]},
                               "message": {"type": "string"}}}}}}},
}


def _openapi_with_refusals(app: FastAPI):
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = generate()
            schema.setdefault("components", {}).setdefault("schemas", {})["HTTPValidationError"] = REFUSAL_SCHEMA
        return app.openapi_schema

    return openapi


def install(app: FastAPI, web: bool = True) -> None:
    """Add the dashboard's routers, its uniform 422 body for malformed requests and (last) the web UI at /."""
    for router in ROUTERS:
        app.include_router(router)
    app.add_exception_handler(RequestValidationError, _malformed)
    app.add_exception_handler(sqlite3.OperationalError, _store_unavailable)
    app.add_exception_handler(OSError, _disk_error)
    app.openapi = _openapi_with_refusals(app)
    app.middleware("http")(_security_headers)
    if web:
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")
