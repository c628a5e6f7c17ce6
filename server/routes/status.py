"""``/api/status``: is the controller running, how well does it keep time, is it safe, is the recorder
alive, is there disk."""

from __future__ import annotations

import time
from pathlib import Path

from fastapi import APIRouter

from sessions.recorder import read_status

from ..deps import DataDirDep, SettingsDep, StoreDep, TelemetryDep, ViewerDep
from ..disk import disk_status

router = APIRouter(prefix="/api/status", tags=["status"])

#: A recorder status older than this is reported silent, s (it writes one every period).
RECORDER_SILENT_S = 3.0


def recorder_status(data_dir: str | Path) -> dict:
    """``{"known", "alive", "age_s", "recording"}``: the recorder's last status file and its trials being written."""
    rec = read_status(data_dir)
    if rec is None:
        return {"known": False, "alive": False, "age_s": None, "recording": []}
    age = time.time() - rec.get("at", 0)
    return {"known": True, "alive": age < RECORDER_SILENT_S, "age_s": round(age, 1),
            "recording": sorted(int(t) for t in rec.get("open", {}))}


@router.get("")
def get_status(telemetry: TelemetryDep, settings: SettingsDep, store: StoreDep, _: ViewerDep,
               data_dir: DataDirDep) -> dict:
    """Controller life cycle, gait state, loop rate and jitter over the last second, safety, recorder, free disk,
    and the simulated patient's falls.

    Returns
    -------
    dict
        ``{"controller": {"running", "plant", "state" (1-4), "loop_hz", "period_err_p99_us",
        "overruns", "trial_id", "stalled" (its lifecycle says running but its last tick is older than
        ``stall_threshold_s``), "stall_max_ms" (the longest tick period in the window if over that threshold, else
        null), ...}, "safety": {"estop", "events", "mode"}, "patient": {"falls" (since the
        controller started), "fallen" (down now, being set back standing), "contacts"} or null
        (a plant without a body model, e.g. the hardware), "recorder": {"known", "alive", "age_s",
        "recording"}, "disk": {"free_bytes", "warn_below_bytes", "trial_min_bytes", "low"},
        "audit_waiting": int}``; ``audit_waiting`` counts audit entries a full disk keeps in memory
        (an e-stop latched then).
    """
    body = telemetry.status()
    body["recorder"] = recorder_status(data_dir)
    body["disk"] = disk_status(settings.data_dir, settings.disk_warn_below_bytes, settings.trial_min_bytes)
    body["audit_waiting"] = store.flush_deferred()
    return body
