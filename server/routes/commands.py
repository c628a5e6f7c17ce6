"""Talking to the controller on behalf of a route: read what runs, send a change, audit it.

Every change follows one path: validate -> send through the mailbox -> wait for the
controller's accepted/refused reply -> append an audit entry saying whether it was applied.
"""

from __future__ import annotations

import math

from fastapi import HTTPException, status

from controller.errors import ParameterError
from controller.ipc import Reply
from controller.params import ControllerConfig, parse
from sessions.store import Store, User

from ..deps import ControllerLink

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


def jsonable(value):
    """``value`` with non-finite floats as text, so any echoed input can be sent as JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return repr(value)


_BOUND_WORDS = {"<=": "at most", ">=": "at least", "<": "less than", ">": "more than",
                "length <=": "at most {} characters long", "length >=": "at least {} characters long"}


def plain_message(what: str, bound: str | None, value, unit: str = "") -> str | None:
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


def refused_422(exc: ParameterError, words=None) -> HTTPException:
    """A 422 naming each refused field, its value and its bound; ``words(problem)`` may give a plain message."""
    problems = [dict(p) for p in jsonable(exc.problems)]
    for p in problems:
        plain = words(p) if words is not None else None
        if plain:
            p["message"] = plain
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         {"message": "refused, nothing applied: " + "; ".join(p["message"] for p in problems),
                          "problems": problems})


def require_reason(reason: str, what: str) -> str:
    """``reason`` stripped; a 422 saying so if it is empty (every gain or mode change needs one)."""
    reason = reason.strip()
    if not reason:
        message = f"say why: every {what} needs a reason, kept in the change log; nothing was applied"
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": message, "problems": [{"field": "reason", "value": "", "bound": "not empty",
                                              "message": message}]})
    return reason


def send_and_audit(ctl: ControllerLink, store: Store, user: User, command: dict, *,
                   action: str, old, new, reason: str = "") -> Reply:
    """Send ``command``; audit it as applied or not; 409 if the controller refused or did not answer.

    503, with nothing sent or audited, when no controller has published its configuration.
    """
    if ctl.config() is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the controller is not running")
    try:
        reply = ctl.send(command, REPLY_TIMEOUT_S)
    except TimeoutError as exc:  # a link that raises instead of replying
        reply = Reply(False, str(exc), {})
    store.audit(user.name, action, old, new, applied=reply.accepted, reason=reason,
                detail="" if reply.accepted else f"refused by the controller: {reply.reason}")
    if not reply.accepted:
        raise HTTPException(status.HTTP_409_CONFLICT, f"the controller refused: {reply.reason}")
    return reply
