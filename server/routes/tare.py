"""``/api/tare``: the static calibration (tare) of the IMUs, started from the dashboard.

The subject stands still and upright; the controller collects about a second of raw IMU
samples and then sets each thigh and shank filter's gyro bias and mounting offset
(`controller.runtime.loop.Loop`, op ``tare``; `controller.hw.angelaa.AngelaaHardware.finish_tare`). The
controller refuses a tare, with its reason, when the leg moves, a trial runs, or the plant has
no IMUs (the simulator). ``POST`` waits for the outcome and audits it: 200 with the offsets
set, 409 with the reason if it was refused (at the start or because the leg moved), 202 if
the controller did not publish the outcome in time (``GET`` reports it later). The audit
entry is written (pending) before the tare is sent: if it cannot be, nothing is sent (503).
"""

from __future__ import annotations

import sqlite3
import time
from typing import Any

from fastapi import APIRouter, HTTPException, Response, status
from pydantic import BaseModel

from controller.runtime.ipc import Reply

from ..deps import ControllerDep, ControllerLink, StoreDep, TherapistDep, ViewerDep
from .commands import AUDIT_FAILED, REPLY_TIMEOUT_S, warn

router = APIRouter(prefix="/api/tare", tags=["tare"])

#: Time beyond the tare's own duration to wait for its outcome, s.
OUTCOME_MARGIN_S = 2.0


class TareSegment(BaseModel):
    """What the tare set for one IMU."""

    angle_offset_deg: float
    gyro_bias_deg_s: float
    samples: int


class TarePublic(BaseModel):
    """The latest tare: ``idle`` (none yet), ``running``, ``done`` or ``refused``."""

    state: str
    seq: int = 0
    duration_s: float | None = None
    reason: str | None = None
    segments: dict[str, TareSegment] | None = None


def _published(ctl: ControllerLink) -> dict | None:
    doc = ctl.config()
    if not isinstance(doc, dict):
        return None
    tare = doc.get("tare")
    return tare if isinstance(tare, dict) else None


@router.get("", summary="the latest static calibration")
def get_tare(user: ViewerDep, ctl: ControllerDep) -> TarePublic:
    if ctl.config() is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the controller is not running")
    return TarePublic(**(_published(ctl) or {"state": "idle"}))


def _wait_outcome(ctl: ControllerDep, seq: int, timeout_s: float) -> dict | None:
    """The published outcome (done or refused) of tare ``seq``; None if none came within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub = _published(ctl)
        if pub is None:   # a controller that does not publish outcomes
            return None
        if pub.get("seq") == seq and pub.get("state") in ("done", "refused"):
            return pub
        time.sleep(0.05)
    return None


@router.post("", summary="tare the IMUs (the subject stands still and upright)",
             responses={202: {"description": "started; the outcome was not published in time"},
                        409: {"description": "refused by the controller, with the reason"}})
def tare(user: TherapistDep, ctl: ControllerDep, store: StoreDep, response: Response) -> TarePublic:
    if ctl.config() is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the controller is not running")
    try:
        entry = store.audit_pending(user.name, "tare", None, None)
    except sqlite3.Error as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, AUDIT_FAILED.format(why=exc)) from None

    def outcome(state: str, detail: str = "", new: Any = None) -> None:
        try:
            store.audit_outcome(entry.id, state, detail, new)
        except sqlite3.Error as exc:   # the tare went out: the entry stays pending
            warn(f"tare: audit entry {entry.id} stays pending ({exc})")

    try:
        reply = ctl.send({"op": "tare"}, REPLY_TIMEOUT_S)
    except TimeoutError as exc:
        reply = Reply(False, str(exc), {"unconfirmed": True})
    if not reply.accepted:
        unconfirmed = bool((reply.detail or {}).get("unconfirmed"))
        outcome("unconfirmed" if unconfirmed else "refused", f"refused by the controller: {reply.reason}")
        raise HTTPException(status.HTTP_409_CONFLICT, f"the controller refused: {reply.reason}")
    started = (reply.detail or {}).get("tare") or {}
    seq = started.get("seq", 0)
    duration = float(started.get("duration_s") or 1.0)
    result = _wait_outcome(ctl, seq, duration + OUTCOME_MARGIN_S)
    if result is None:
        outcome("unconfirmed", "tare started; its outcome was not published in time", {"seq": seq})
        response.status_code = status.HTTP_202_ACCEPTED
        return TarePublic(state="running", seq=seq, duration_s=duration)
    if result["state"] == "refused":
        reason = result.get("reason", "")
        outcome("refused", f"tare not applied: {reason}")
        raise HTTPException(status.HTTP_409_CONFLICT, f"the tare was not applied: {reason}")
    outcome("applied", "", result.get("segments"))
    return TarePublic(**result)
