"""``/api/status``: is the controller running, how well does it keep time, is it safe, is there disk."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import SettingsDep, StoreDep, TelemetryDep, ViewerDep
from ..disk import disk_status

router = APIRouter(prefix="/api/status", tags=["status"])


@router.get("")
def get_status(telemetry: TelemetryDep, settings: SettingsDep, store: StoreDep, _: ViewerDep) -> dict:
    """Controller life cycle, gait state, loop rate and jitter over the last second, safety, free disk.

    Returns
    -------
    dict
        ``{"controller": {"running", "plant", "state" (1-4), "loop_hz", "period_err_p99_us",
        "overruns", ...}, "safety": {"estop", "events", "mode"}, "disk": {"free_bytes",
        "warn_below_bytes", "trial_min_bytes", "low"}, "audit_waiting": int}``;
        ``audit_waiting`` counts audit entries a full disk keeps in memory (an e-stop latched then).
    """
    body = telemetry.status()
    body["disk"] = disk_status(settings.data_dir, settings.disk_warn_below_bytes, settings.trial_min_bytes)
    body["audit_waiting"] = store.flush_deferred()
    return body
