"""Limits on what a request may be, checked before any route sees it (an ASGI middleware).

* ``Host`` must name this server (`server.auth.host_allowed`): 421 otherwise, and a websocket
  is refused, so a DNS name rebound to this machine reaches nothing.
* A body is at most ``max_body_bytes`` (default 1 MB): 413, decided from ``Content-Length``
  before reading, or while reading a chunked body.
* A JSON body nests at most ``json_max_depth`` levels (default 32; the deepest the API needs is
  3) and each string in it is text a record may hold: no lone surrogate (``"\\ud800"``), no NUL,
  no bidirectional control (U+202A-U+202E, U+2066-U+2069, which can make a note read other
  than it is stored). 422 naming the field otherwise; nothing reaches the routes.

A refused request costs at most the limit in memory, and its answer is a few hundred bytes
whatever the input (errors echo at most a short prefix of a value, `server.routes.commands.jsonable`).
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .auth import host_allowed

#: Characters a stored text may not hold (see the module docstring).
BAD_CHARS = re.compile("[\x00\u202a-\u202e\u2066-\u2069]")
_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_DEPTH = np.zeros(256, np.int8)
_DEPTH[[ord("["), ord("{")]] = 1
_DEPTH[[ord("]"), ord("}")]] = -1


def json_depth(body: bytes) -> int:
    """Deepest nesting of ``[`` and ``{`` outside strings in a JSON text (no recursion, no parse)."""
    skeleton = _STRINGS.sub(b'""', body)
    if not skeleton:
        return 0
    return int(np.cumsum(_DEPTH[np.frombuffer(skeleton, np.uint8)], dtype=np.int64).max(initial=0))


def bad_text(value: Any) -> tuple[str, str] | None:
    """(field path, what is wrong) of the first string in a parsed JSON value no record may hold."""
    stack: list[tuple[str, Any]] = [("", value)]
    while stack:
        path, v = stack.pop()
        if isinstance(v, dict):
            for k, item in v.items():
                where = f"{path}.{k}" if path else str(k)
                if (why := _text_problem(k)) is not None:
                    return _clean(where), f"a field name holds {why}"
                stack.append((where, item))
        elif isinstance(v, list):
            stack.extend((f"{path}.{i}" if path else str(i), item) for i, item in enumerate(v))
        elif isinstance(v, str) and (why := _text_problem(v)) is not None:
            return _clean(path) or "(body)", f"the text holds {why}"
    return None


def _text_problem(s: str) -> str | None:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return "a lone surrogate (half of a UTF-16 pair), which is not a character"
    m = BAD_CHARS.search(s)
    if m is None:
        return None
    return "a NUL character" if m.group() == "\x00" else f"a bidirectional control character (U+{ord(m.group()):04X})"


def _clean(path: str) -> str:
    path = path if len(path) <= 80 else path[:80] + "..."
    return path.encode("utf-8", "backslashreplace").decode()


class RequestLimits:
    """ASGI middleware applying the limits of this module.

    Parameters
    ----------
    app : ASGI app
    bind_host : str
        The address the server listens on (``--host``).
    allowed_hosts : tuple of str
        Further names the server is reached by (``--allowed-host``).
    max_body_bytes : int
    json_max_depth : int
    """

    def __init__(self, app: ASGIApp, bind_host: str, allowed_hosts: tuple[str, ...] = (),
                 max_body_bytes: int = 1_000_000, json_max_depth: int = 32) -> None:
        self.app = app
        self.bind_host = bind_host
        self.allowed_hosts = tuple(allowed_hosts)
        self.max_body_bytes = max_body_bytes
        self.json_max_depth = json_max_depth

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.lower(): v for k, v in scope.get("headers", ())}
        host = headers.get(b"host", b"").decode("latin-1")
        if not host_allowed(host, self.bind_host, self.allowed_hosts):
            return await _refuse_host(scope, receive, send, host)
        if scope["type"] == "websocket" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            return await self.app(scope, receive, send)
        refusal = self._length_refusal(headers.get(b"content-length"))
        if refusal is not None:
            return await _answer(send, *refusal)
        body = await self._read_body(receive, send)
        if body is None:
            return None
        problem = self._json_problem(body) if b"json" in headers.get(b"content-type", b"") else None
        if problem is not None:
            field, why = problem
            return await _answer(send, 422, {"message": "malformed request, nothing applied", "problems": [
                {"field": field, "value": None, "bound": None, "message": why}]})
        return await self.app(scope, _replay(body, receive), send)

    def _length_refusal(self, length: bytes | None) -> tuple[int, str] | None:
        """(status, detail) for a ``Content-Length`` that is no number or above the limit, else None."""
        if length is None:
            return None
        if not length.isdigit():
            return 400, "Content-Length must be a number of bytes"
        if int(length) > self.max_body_bytes:
            return 413, self._too_large(int(length))
        return None

    async def _read_body(self, receive: Receive, send: Send) -> bytes | None:
        """The whole body; None once the client left or the body passed the limit (413 sent)."""
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await _answer(send, 413, self._too_large(size, at_least=True))
                return None
            chunks.append(chunk)
            if not msg.get("more_body", False):
                return b"".join(chunks)

    def _too_large(self, n: int, at_least: bool = False) -> str:
        return (f"the request body is {'more than ' if at_least else ''}{n} bytes; at most "
                f"{self.max_body_bytes} are accepted: send less (a gain change, a note or an answer is a few KB)")

    def _json_problem(self, body: bytes) -> tuple[str, str] | None:
        if not body.strip():
            return None
        depth = json_depth(body)
        if depth > self.json_max_depth:
            return "(body)", f"the JSON nests {depth} levels deep; at most {self.json_max_depth} are accepted"
        try:
            value = json.loads(body)
        except (ValueError, RecursionError):
            return None   # not JSON: the route's parser says what is wrong
        return bad_text(value)


async def _refuse_host(scope: Scope, receive: Receive, send: Send, host: str) -> None:
    if scope["type"] == "websocket":
        await receive()
        return await send({"type": "websocket.close", "code": 1008, "reason": "unknown Host"})
    return await _answer(send, 421, f"this server does not serve the host {host[:60]!r}: open the dashboard "
                         "by the address `kneetune serve` printed (or name it with --allowed-host)")


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that hands the body already read to the app once, then the client's next messages."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


async def _answer(send: Send, code: int, detail: Any) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": code,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
