"""``/api/estop``: latch the controller's e-stop (torque off, passive damping) and clear it.

Anyone logged in may latch it (a viewer watching the patient too); only a therapist may clear
it. The audit entry and the answer name who did it; a trial running at the time is marked.
"""

from __future__ import annotations

import sqlite3

from fastapi import APIRouter
from pydantic import BaseModel

from ..deps import ClinicDep, ControllerDep, StoreDep, TherapistDep, ViewerDep
from .commands import send_and_audit, warn

router = APIRouter(prefix="/api/estop", tags=["estop"])


class EstopPublic(BaseModel):
    """The latch as the controller confirmed it, who set it, and the trial it marked (if one ran)."""

    estop: bool
    by: str
    trial_id: int | None = None


@router.post("", summary="latch the e-stop (any logged-in role)")
def estop(user: ViewerDep, ctl: ControllerDep, store: StoreDep, clinic: ClinicDep) -> EstopPublic:
    send_and_audit(ctl, store, user, {"op": "estop"}, action="estop", old=None, new=True,
                   reason=f"latched by {user.name} ({user.role})", safety=True)
    try:
        trial = clinic.mark_running_trial(estop=True)
        if trial is not None:
            clinic.add_safety_event(trial.session_id, trial.id, "estop",
                                    f"the e-stop was latched by {user.name} ({user.role}) during the trial")
    except sqlite3.Error as exc:   # latched all the same: the recording's safety flags still show it
        warn(f"e-stop latched by {user.name}; the running trial could not be marked ({exc})")
        trial = None
    return EstopPublic(estop=True, by=user.name, trial_id=trial.id if trial else None)


@router.post("/reset", summary="clear the e-stop latch (therapist)")
def reset(user: TherapistDep, ctl: ControllerDep, store: StoreDep) -> EstopPublic:
    send_and_audit(ctl, store, user, {"op": "reset_estop"}, action="estop", old=True, new=False)
    return EstopPublic(estop=False, by=user.name)
