"""Talking to the controller on behalf of a route: read what runs, send a change, audit it.

Every change follows one path: validate -> write a ``pending`` audit entry -> send through the
mailbox -> wait for the controller's reply -> mark the entry ``applied``, ``refused`` or
``unconfirmed`` (no reply in time: it may still apply). If the pending entry cannot be written
(the data disk is full) nothing is sent and the answer is 503. The one exception is latching the
e-stop (``safety=True``): it is sent whatever the disk, and its entry waits in memory until the
disk takes it (`sessions.store.Store.audit_later`).
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Callable
from typing import Any

from fastapi import HTTPException, status

from controller.errors import ParameterError
from controller.law.params import ControllerConfig, parse
from controller.logs import logger
from controller.runtime.ipc import Reply
from sessions.store import Store

from ..accounts import User
from ..deps import ControllerLink

log = logger("server")

#: How long a route waits for the controller's reply, s.
REPLY_TIMEOUT_S = 2.0


def applied_config(ctl: ControllerLink) -> ControllerConfig:
    """The configuration the controller runs (503 if it has published none or an unreadable one)."""
    doc = ctl.config()
    if isinstance(doc, dict) and isinstance(doc.get("config"), dict):
        doc = doc["config"]
    if doc is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the controller has not started yet")
    try:
        return parse(ControllerConfig, doc)
    except ParameterError:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                            "the controller runs a configuration this server cannot read: "
                            "restart `kneetune serve`") from None


#: Characters of an echoed input value kept in an error body.
ECHO_CHARS = 80
#: Containers deeper than this are echoed as "..." (the parser's own limit is in `server.limits`).
ECHO_DEPTH = 4


def _text(s: str) -> str:
    s = s if len(s) <= ECHO_CHARS else s[:ECHO_CHARS] + "..."
    return s.encode("utf-8", "backslashreplace").decode("utf-8")  # a lone surrogate as \ud800


def jsonable(value: Any, _depth: int = 0) -> Any:
    """A short, JSON-encodable echo of an input value for an error body.

    Non-finite floats become text, strings are cut to `ECHO_CHARS` (lone surrogates escaped),
    containers keep their first 10 items and `ECHO_DEPTH` levels: an error never repeats a
    large or deep input.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, str):
        return _text(value)
    if value is None or isinstance(value, int | float | bool):
        return value
    if isinstance(value, dict | list | tuple):
        if _depth >= ECHO_DEPTH:
            return "..."
        items = list(value.items())[:10] if isinstance(value, dict) else list(value)[:10]
        if isinstance(value, dict):
            return {_text(str(k)): jsonable(v, _depth + 1) for k, v in items}
        return [jsonable(v, _depth + 1) for v in items]
    return _text(repr(value))


_BOUND_WORDS = {"<=": "at most", ">=": "at least", "<": "less than", ">": "more than",
                "length <=": "at most {} characters long", "length >=": "at least {} characters long"}


def plain_message(what: str, bound: str | None, value: Any, unit: str = "") -> str | None:
    """A refusal in words, e.g. ``k_i in state 3 must be at most 10 Nm/deg; you entered 500`` (None without a bound)."""
    if not bound:
        return None
    op, _, limit = bound.rpartition(" ")
    words = _BOUND_WORDS.get(op)
    if words is None:
        return None
    limit_text = words.format(limit) if "{}" in words else f"{words} {limit}{' ' + unit if unit else ''}"
    if op.startswith("length") or value is None or isinstance(value, dict | list | str):
        return f"{what} must be {limit_text}"  # never echo text (it may be a password)
    return f"{what} must be {limit_text}; you entered {value}"


def refused_422(exc: ParameterError, words: Callable[[dict[str, Any]], str | None] | None = None) -> HTTPException:
    """A 422 naming each refused field, its value and its bound; ``words(problem)`` may give a plain message."""
    problems = [dict(p) for p in jsonable(exc.problems)]
    for p in problems:
        plain = words(p) if words is not None else None
        if plain:
            p["message"] = plain
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         {"message": "refused, nothing applied: " + "; ".join(p["message"] for p in problems),
                          "problems": problems})


def reason_missing(message: str) -> HTTPException:
    """The 422 for an empty ``reason`` field, in the form of every 422."""
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
        "message": message, "problems": [{"field": "reason", "value": "", "bound": "not empty", "message": message}]})


def require_reason(reason: str, what: str) -> str:
    """``reason`` stripped; a 422 saying so if it is empty (every gain or mode change needs one)."""
    reason = reason.strip()
    if not reason:
        raise reason_missing(f"say why: every {what} needs a reason, kept in the change log; nothing was applied")
    return reason


#: What a 503 says when the audit log cannot be written.
AUDIT_FAILED = ("the audit log cannot be written ({why}), so nothing was sent to the controller: "
                "free space on the data disk (see the disk figures in /api/status) and try again")


def warn(msg: str) -> None:
    """A warning on the server's console and in its log file (never raises: `controller.logs`)."""
    log.warning(msg)


def send_and_audit(ctl: ControllerLink, store: Store, user: User, command: dict[str, Any], *,
                   action: str, old: Any, new: Any, reason: str = "", safety: bool = False,
                   on_applied: Callable[[int], object] | None = None) -> Reply:
    """Audit ``command`` as pending, send it, mark the entry with the outcome.

    ``on_applied(entry_id)`` is called once the controller applied it (to link the audit entry).

    409 if the controller refused or did not answer (the entry says ``refused`` or
    ``unconfirmed``); 503, nothing sent, when no controller runs or the audit entry cannot be
    written. With ``safety`` (the e-stop latch) the command is sent even then, and the entry is
    kept in memory until the disk takes it.
    """
    if ctl.config() is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the controller is not running")
    try:
        entry = store.audit_pending(user.name, action, old, new, reason=reason)
    except sqlite3.Error as exc:
        if not safety:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, AUDIT_FAILED.format(why=exc)) from None
        entry = None
        warn(f"{action}: the audit log cannot be written ({exc}); sent anyway, the entry waits in memory")
    try:
        reply = ctl.send(command, REPLY_TIMEOUT_S)
    except TimeoutError as exc:  # a link that raises instead of replying
        reply = Reply(False, str(exc), {"unconfirmed": True})
    outcome = "applied" if reply.accepted else "unconfirmed" if (reply.detail or {}).get("unconfirmed") \
        else "refused"
    detail = {"applied": "", "refused": f"refused by the controller: {reply.reason}",
              "unconfirmed": f"no answer from the controller, it may still apply: {reply.reason}"}[outcome]
    if entry is None:
        store.audit_later(user.name, action, old, new, status=outcome, reason=reason,
                          detail=f"{detail} (written late: the disk was full)".lstrip())
    else:
        try:
            store.audit_outcome(entry.id, outcome, detail)
        except sqlite3.Error as exc:   # the change went out: say so, the entry stays pending
            warn(f"{action}: audit entry {entry.id} stays 'pending', its outcome ({outcome}) "
                 f"could not be written: {exc}")
    if not reply.accepted:
        raise HTTPException(status.HTTP_409_CONFLICT, f"the controller refused: {reply.reason}"
                            if outcome == "refused" else f"the controller did not confirm: {reply.reason}; "
                            "reload to see what runs")
    if on_applied is not None and entry is not None:
        try:
            on_applied(entry.id)
        except sqlite3.Error as exc:   # the change went out and is audited; only the link is missing
            warn(f"{action}: audit entry {entry.id} applied, its link could not be written: {exc}")
    return reply


def switch_mode(ctl: ControllerLink, store: Store, user: User, impedance: str | None, humrac: bool | None,
                reason: str, on_switched: Callable[[], object] | None = None) -> None:
    """Switch the impedance model and/or HuMRAC where they differ from what runs, each audited (409 if
    refused); None leaves one as it is; ``on_switched()`` after each applied switch. The caller holds the
    command lock."""
    cfg = applied_config(ctl)
    if impedance is not None and impedance != cfg.schedule.impedance:
        send_and_audit(ctl, store, user, {"op": "set_impedance", "model": impedance,
                                          "expected_version": cfg.schedule.version},
                       action="impedance", old=cfg.schedule.impedance, new=impedance, reason=reason)
        if on_switched:
            on_switched()
    if humrac is not None and humrac != cfg.humrac_enabled:
        send_and_audit(ctl, store, user, {"op": "set_humrac", "enabled": humrac},
                       action="humrac", old=cfg.humrac_enabled, new=humrac, reason=reason)
        if on_switched:
            on_switched()
