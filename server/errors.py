"""Every error the API answers, as a JSON ``detail`` (never a 500 for a known cause).

A malformed request is a 422 whose ``detail`` is ``{"message", "problems": [{field, value, bound,
message}]}`` (`REFUSAL_SCHEMA`, which the OpenAPI shows for every 422); a store or disk that cannot
be written is a 503 saying to free space; `sessions.clinic.NotFound` (and an id too large for
SQLite) is a 404, `Conflict` a 409; an unreadable protocol or instrument file a 422 saying to fix it.
"""

from __future__ import annotations

import errno
import sqlite3
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi import status as http_status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from sessions.clinic import Conflict, NotFound
from sessions.instruments import InstrumentError
from sessions.protocol import ProtocolError

from .routes.commands import jsonable, plain_message

_FREE_SPACE = "free space on the data disk (see the disk figures in /api/status) and try again"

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


def _problem(err: dict[str, Any]) -> dict[str, Any]:
    loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "header")]
    ctx = err.get("ctx") or {}
    bound = next((f"{op} {ctx[k]}" for k, op in (("ge", ">="), ("le", "<="), ("gt", ">"), ("lt", "<"),
                                                    ("min_length", "length >="), ("max_length", "length <="))
                  if k in ctx), None)
    field = ".".join(loc) or "(body)"
    value = jsonable(err.get("input")) if loc else None
    return {"field": field, "value": value, "bound": bound,
            "message": plain_message(field, bound, value) or err.get("msg", "invalid")}


async def _malformed(request: Request, exc: RequestValidationError) -> JSONResponse:
    problems = [_problem(e) for e in exc.errors()]
    return JSONResponse({"detail": {"message": "malformed request, nothing applied", "problems": problems}},
                        status_code=http_status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _store_unavailable(request: Request, exc: Exception) -> JSONResponse:
    """A store that cannot be written (a full disk, a locked file) is a 503 saying so, not a 500."""
    return JSONResponse({"detail": f"the session store could not be written ({exc}), nothing was changed: "
                                   f"{_FREE_SPACE}"}, status_code=http_status.HTTP_503_SERVICE_UNAVAILABLE)


async def _disk_error(request: Request, exc: OSError) -> JSONResponse:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return JSONResponse({"detail": f"the data disk is full ({exc.strerror}): {_FREE_SPACE}"},
                            status_code=http_status.HTTP_503_SERVICE_UNAVAILABLE)
    raise exc


async def _not_found(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=404)


async def _conflict(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _id_out_of_range(_request: Request, exc: Exception) -> JSONResponse:
    if "SQLite INTEGER" in str(exc):   # an id beyond 64 bits: sqlite3 cannot bind it, and no row has it
        return JSONResponse({"detail": "no such record"}, status_code=404)
    raise exc


async def _bad_file(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": f"{exc}: fix the file and try again"}, status_code=422)


def _openapi_with_refusals(app: FastAPI) -> Callable[[], dict[str, Any]]:
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            schema.setdefault("components", {}).setdefault("schemas", {})["HTTPValidationError"] = REFUSAL_SCHEMA
            return schema
        return app.openapi_schema

    return openapi


def install(app: FastAPI) -> None:
    """Add the error handlers to ``app`` and show `REFUSAL_SCHEMA` as the body of every 422 in its OpenAPI."""
    app.add_exception_handler(NotFound, _not_found)
    app.add_exception_handler(Conflict, _conflict)
    app.add_exception_handler(OverflowError, _id_out_of_range)
    app.add_exception_handler(ProtocolError, _bad_file)
    app.add_exception_handler(InstrumentError, _bad_file)
    # starlette types a handler's exception as Exception, whatever class it is registered for
    app.add_exception_handler(RequestValidationError, _malformed)  # type: ignore[arg-type]
    app.add_exception_handler(sqlite3.OperationalError, _store_unavailable)
    app.add_exception_handler(OSError, _disk_error)  # type: ignore[arg-type]
    app.openapi = _openapi_with_refusals(app)  # type: ignore[method-assign]  # FastAPI's way to amend its OpenAPI
