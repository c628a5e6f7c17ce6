"""``/api/estop``: latch the controller's e-stop (torque off, passive damping) and clear it."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from ..deps import ControllerDep, StoreDep, TherapistDep
from .commands import send_and_audit

router = APIRouter(prefix="/api/estop", tags=["estop"])


class EstopPublic(BaseModel):
    """The latch as the controller confirmed it."""

    estop: bool


@router.post("", summary="latch the e-stop")
def estop(user: TherapistDep, ctl: ControllerDep, store: StoreDep) -> EstopPublic:
    send_and_audit(ctl, store, user, {"op": "estop"}, action="estop", old=None, new=True, safety=True)
    return EstopPublic(estop=True)


@router.post("/reset", summary="clear the e-stop latch")
def reset(user: TherapistDep, ctl: ControllerDep, store: StoreDep) -> EstopPublic:
    send_and_audit(ctl, store, user, {"op": "reset_estop"}, action="estop", old=True, new=False)
    return EstopPublic(estop=False)
