"""``/api/status``: is the controller running, how well does it keep time, is it safe."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import TelemetryDep, ViewerDep

router = APIRouter(prefix="/api/status", tags=["status"])


@router.get("")
def get_status(telemetry: TelemetryDep, _: ViewerDep) -> dict:
    """Controller life cycle, gait state, loop rate and jitter over the last second, safety,
    and the simulated patient's falls.

    Returns
    -------
    dict
        ``{"controller": {"running", "plant", "state" (1-4), "loop_hz", "period_err_p99_us",
        "overruns", ...}, "safety": {"estop", "events", "mode"}, "patient": {"falls" (since the
        controller started), "fallen" (down now, being set back standing), "contacts"} or null
        (a plant without a body model, e.g. the hardware)}``.
    """
    return telemetry.status()
