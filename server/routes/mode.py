"""``/api/mode``: the impedance model (ViscImp eq. 1 / NeurImp eq. 2-4) and the HuMRAC switch.

Every switch needs a ``reason`` (else 422); one applied while a trial runs is marked on it.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field

from controller.law.params import ImpedanceModel

from ..deps import ClinicDep, CommandLockDep, ControllerDep, ControllerLink, StoreDep, TherapistDep, ViewerDep
from .commands import applied_config, require_reason, switch_mode

router = APIRouter(prefix="/api/mode", tags=["mode"])


class ModePublic(BaseModel):
    """What runs: the impedance model, HuMRAC on or off, and the schedule version."""

    impedance: ImpedanceModel
    humrac: bool
    version: int


class ModeUpdate(BaseModel):
    """Either or both of the switches; what is left out stays as it is."""

    model_config = ConfigDict(extra="forbid", strict=True)
    impedance: Literal["viscimp", "neurimp"] | None = None
    humrac: bool | None = None
    reason: str = Field(default="", max_length=500, description="why (kept in the audit log); required")


def _public(ctl: ControllerLink) -> ModePublic:
    cfg = applied_config(ctl)
    return ModePublic(impedance=cfg.schedule.impedance, humrac=cfg.humrac_enabled, version=cfg.schedule.version)


@router.get("", summary="the impedance model and HuMRAC state")
def get_mode(_: ViewerDep, ctl: ControllerDep) -> ModePublic:
    return _public(ctl)


@router.put("", summary="switch the impedance model and/or HuMRAC",
            responses={409: {"description": "refused by the controller"}})
def put_mode(body: ModeUpdate, user: TherapistDep, ctl: ControllerDep, store: StoreDep,
             lock: CommandLockDep, clinic: ClinicDep) -> ModePublic:
    if body.impedance is None and body.humrac is None:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            {"message": "nothing to change", "problems": [
                                {"field": "impedance", "value": None, "bound": "viscimp or neurimp",
                                 "message": "give impedance and/or humrac"}]})
    reason = require_reason(body.reason, "switch of the impedance model or HuMRAC")
    with lock:
        switch_mode(ctl, store, user, body.impedance, body.humrac, reason,
                    on_switched=lambda: clinic.mark_running_trial(gain_change=True))
    return _public(ctl)
