"""``/api/safety-events``: what happened to the patient and the loop, newest first: falls, stalls, e-stops
seen in a trial's recording, lost samples. The change log's timeline interleaves them with the changes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from sessions.models import SafetyEvent

from ..deps import ClinicDep, ViewerDep

router = APIRouter(prefix="/api/safety-events", tags=["safety"])


@router.get("", summary="safety events of every session and of none, newest first")
def get_safety_events(_: ViewerDep, clinic: ClinicDep,
                      limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[SafetyEvent]:
    return clinic.recent_safety_events(limit)
