"""What the report says about safety events, the audit log and trial marks, in the therapist's words.

* `recorded_safety`: the safety flags of one recording (`controller.law.safety.Event`) as named
  episodes (how often, how long, first when), instead of a hex mask;
* `trial_marks`: whether a trial saw an e-stop and how many gain changes ran during it, from the
  safety events and the audit log within the trial's time window;
* `describe_change`: one audit entry's old -> new as a sentence (changed fields only, by name);
* `end_settings`: the gain schedule the session ended with, and how it differs from Table I.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.law.params import GainSchedule
from controller.law.safety import Event
from controller.runtime.ipc import Flag

from .protocol import MODE_LABELS
from .report_text import Texts

if TYPE_CHECKING:
    from .models import SafetyEvent, Trial
    from .store import AuditEntry

#: Fields of one state's gains, in Table I order (the report's gain columns).
GAIN_FIELDS = ("K", "B", "k_i", "b_i", "k_MS", "b_MS", "k_GTO", "theta_set_deg", "exit_theta_deg",
               "exit_dtheta_deg_s")
#: Audit actions that change what the controller runs during a trial.
GAIN_ACTIONS = ("gains", "impedance", "humrac")
#: Stored safety event kinds that are an e-stop.
ESTOP_KINDS = ("estop", "estop latched", "estop during trial")


def safety_kind(e: SafetyEvent) -> str:
    """The kind a stored safety event stands for. A latch pressed during a trial was once stored as
    ``estop latched`` (the kind of a latch still set when the trial stopped): told apart by its detail."""
    if e.kind == "estop latched" and "during the trial" in (e.detail or ""):
        return "estop"
    return e.kind
_TRIAL_RE = re.compile(r"\btrial (\d+)\b")
_FLAGS_RE = re.compile(r"0x([0-9a-f]+) raised in (\d+) ticks")


def fall_starts_s(records: np.ndarray) -> list[float]:
    """When the simulated patient fell in a recording: s from its first sample, one per fall (a rise
    of ``fallen``). Empty without a patient (the hardware senses no body: ``contacts`` -1 throughout)."""
    names = records.dtype.names or ()
    if "fallen" not in names or not len(records) or (records["contacts"] < 0).all():
        return []
    down = records["fallen"] != 0
    starts = np.flatnonzero(down[1:] & ~down[:-1]) + 1
    if down[0]:
        starts = np.concatenate(([0], starts))
    return ((records["t_ns"][starts].astype(np.int64) - int(records["t_ns"][0])) * 1e-9).tolist()


def recorded_safety(records: np.ndarray) -> list[dict[str, Any]]:
    """Each safety flag raised in a recording: ``{"flag", "episodes", "ticks", "first_s", "first_for_s",
    "at_end"}``.

    An episode is a run of consecutive ticks with the flag set; ``first_s`` is seconds from the
    trial's first sample, ``first_for_s`` how long the first episode lasted, ``at_end`` whether the
    flag was still set on the last sample (an e-stop still latched when the trial ended). The e-stop
    latch (`controller.runtime.ipc.Flag.ESTOP`) counts as ``ESTOP``, a fall of the simulated patient
    (`fall_starts_s`, the time on the ground as its ticks) as ``FALL``.
    """
    if not len(records):
        return []
    ev = records["safety_events"].astype(np.int64)
    latched = (records["flags"].astype(np.int64) & int(Flag.ESTOP)) != 0
    t_s = (records["t_ns"].astype(np.int64) - int(records["t_ns"][0])) * 1e-9
    out: list[dict[str, Any]] = []
    for e in Event:
        on = (ev & int(e)) != 0
        if e is Event.ESTOP:
            on |= latched
        ticks = int(np.count_nonzero(on))
        if not ticks:
            continue
        episodes = int(on[0]) + int(np.count_nonzero(on[1:] & ~on[:-1]))
        first = int(np.argmax(on))
        off = np.flatnonzero(~on[first:])
        first_end = first + int(off[0]) if len(off) else len(on) - 1
        out.append({"flag": e.name, "episodes": episodes, "ticks": ticks, "first_s": float(t_s[first]),
                    "first_for_s": float(t_s[first_end] - t_s[first]), "at_end": bool(on[-1])})
    falls = fall_starts_s(records)
    if falls:
        down = records["fallen"] != 0
        first = int(np.argmax(down))
        up = np.flatnonzero(~down[first:])
        first_end = first + int(up[0]) if len(up) else len(down) - 1
        out.append({"flag": "FALL", "episodes": len(falls), "ticks": int(np.count_nonzero(down)),
                    "first_s": falls[0], "first_for_s": float(t_s[first_end] - t_s[first]),
                    "at_end": bool(down[-1]), "starts_s": falls})
    return out


def flags_of_detail(detail: str) -> list[str]:
    """Flag names of a stored ``safety flags 0x... raised in N ticks`` detail (no recording at hand)."""
    m = _FLAGS_RE.search(detail)
    return [str(e.name) for e in Event if m and int(m.group(1), 16) & int(e)]


def trial_of(detail: str) -> int | None:
    """The trial an audit entry's detail names (``session 3 trial 7``), if any."""
    m = _TRIAL_RE.search(detail or "")
    return int(m.group(1)) if m else None


def trial_marks(trial: Trial, safety: list[SafetyEvent], audit: list[AuditEntry],
                recorded: list[dict[str, Any]] | None = None) -> dict[str, int]:
    """``{"estop": bool, "gain_changes": int}`` of one trial.

    An e-stop: a safety event of the trial (or in its time window) of an e-stop kind, an applied
    e-stop audit entry in the window, or the e-stop latch in its recording. Gain changes: applied
    audit entries of `GAIN_ACTIONS` strictly inside the window (the mode switch of the trial's own
    start is audited just before ``started_at``).
    """
    end = trial.ended_at if trial.ended_at is not None else float("inf")

    def inside(at: float) -> bool:
        return trial.started_at < at <= end

    estop = any(e.kind in ESTOP_KINDS and (e.trial_id == trial.id or (e.trial_id is None and inside(e.at)))
                for e in safety)
    estop |= any(a.action == "estop" and a.applied and a.new is True and inside(a.at) for a in audit)
    estop |= any(r["flag"] in ("ESTOP", "BOARD_ESTOP") for r in recorded or [])
    changes = sum(1 for a in audit if a.action in GAIN_ACTIONS and a.applied and inside(a.at))
    return {"estop": bool(estop), "gain_changes": changes}


def _value(v: Any, tx: Texts, digits: int = 3) -> str:
    if isinstance(v, bool):
        return tx("on") if v else tx("off")
    if isinstance(v, int | float):
        return tx.num(float(v), digits).rstrip("0").rstrip(",.") if isinstance(v, float) else str(v)
    if v is None:
        return "-"
    return MODE_LABELS.get(str(v), {"viscimp": "ViscImp", "neurimp": "NeurImp"}.get(str(v), str(v)))


def schedule_diff(old: dict[str, Any], new: dict[str, Any], tx: Texts, impedance: bool = True) -> list[str]:
    """The gains and exit conditions that differ between two schedules, one phrase each (and the
    impedance model, unless ``impedance`` is False: Table I holds gains of both models)."""
    out = []
    if impedance and old.get("impedance") != new.get("impedance"):
        out.append(f"{tx('f_impedance')} {_value(old.get('impedance'), tx)} → {_value(new.get('impedance'), tx)}")
    for k in (1, 2, 3, 4):
        a, b = old.get(f"state{k}") or {}, new.get(f"state{k}") or {}
        for f in GAIN_FIELDS:
            if a.get(f) != b.get(f):
                out.append(tx("diff_row", state=k, name=tx(f"state_{k}"), field=tx(f"g_{f}"),
                              table=_value(a.get(f), tx), now=_value(b.get(f), tx)))
    return out


def _leaf_diff(old: Any, new: Any, tx: Texts) -> list[str]:
    old = old if isinstance(old, dict) else {}
    new = new if isinstance(new, dict) else {}
    out = []
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            name = tx(f"f_{k}") if tx.has(f"f_{k}") else k.replace("_", " ")
            before = "" if k not in old else f"{_short(_value(old[k], tx))} → "
            out.append(f"{name}: {before}{_short(_value(new.get(k), tx))}")
    return out


def _short(s: str, n: int = 120) -> str:
    s = " ".join(str(s).split())
    return s if len(s) <= n else s[:n - 1] + "…"


def describe_change(e: AuditEntry, tx: Texts, max_items: int = 6) -> str:
    """One audit entry's change in words (changed fields only; never raw JSON)."""
    items = _change_items(e, tx)
    if len(items) > max_items:
        items = [*items[:max_items], tx("more", n=len(items) - max_items)]
    return "; ".join(items)


def _change_items(e: AuditEntry, tx: Texts) -> list[str]:
    a, old, new = e.action, e.old, e.new
    if a == "gains" and isinstance(old, dict) and isinstance(new, dict):
        items = schedule_diff(old, new, tx)
    elif a in ("impedance", "humrac"):
        items = [f"{_value(old, tx)} → {_value(new, tx)}"]
    elif a == "estop":
        items = [tx("estop_latched") if new is True else tx("estop_reset")]
    elif a == "trial.start" and isinstance(new, dict):
        items = [tx("trial_started", trial=trial_of(e.detail) or "?", mode=_value(new.get("control_mode"), tx),
                    condition=new.get("condition", "?"), slot=new.get("slot", "?"))]
    elif a == "trial.stop":
        items = [f"{tx('status_running')} → {tx('status_' + str(new)) if tx.has('status_' + str(new)) else new}"]
    elif a == "session.create" and isinstance(new, dict):
        items = [tx("session_opened", protocol=new.get("protocol", "?"),
                    order=", ".join(map(str, new.get("condition_order") or [])))]
    elif a == "questionnaire.response" and isinstance(new, dict):
        items = [tx("answers", answers=", ".join(f"{k} {_value(v, tx)}" for k, v in new.items()))]
    elif a in ("session.notes", "subject.notes"):
        items = [f"“{_short(old or '', 60)}” → “{_short(new or '', 200)}”"]
    elif a == "tare" and isinstance(new, dict):
        items = [_short(", ".join(f"{k}" for k in new))]
    else:
        items = _leaf_diff(old, new, tx)
    return items


def action_label(action: str, tx: Texts) -> str:
    """An audit action in words (the action's own name if the catalogue has none)."""
    key = f"act_{action}"
    return tx(key) if tx.has(key) else action


def end_settings(trials: list[Trial], audit: list[AuditEntry]) -> tuple[dict[str, Any], bool | None, str, Any]:
    """The schedule and HuMRAC state the session ended with: ``(schedule, humrac, source, ref)``.

    ``source`` is ``"change"`` (the last applied gain change, ``ref`` its time), ``"trial"`` (the
    last trial's snapshot, ``ref`` its id) or ``"default"`` (Table I).
    """
    last_trial = max(trials, key=lambda t: t.started_at, default=None)
    changes = [a for a in audit if a.applied and a.action == "gains" and isinstance(a.new, dict)]
    last_change = changes[-1] if changes else None
    humrac_changes = [a for a in audit if a.applied and a.action == "humrac" and isinstance(a.new, bool)]
    if last_change is not None and (last_trial is None or last_change.at > last_trial.started_at):
        sched, source, ref = last_change.new, "change", last_change.at
    elif last_trial is not None:
        sched, source, ref = last_trial.schedule, "trial", last_trial.id
    else:
        return GainSchedule().model_dump(mode="json"), None, "default", None
    humrac = last_trial.humrac if last_trial is not None else None
    if humrac_changes and (last_trial is None or humrac_changes[-1].at > last_trial.started_at):
        humrac = humrac_changes[-1].new
    return sched, humrac, source, ref


def table_i() -> dict[str, Any]:
    """Table I as schedule JSON (the reference the summary compares with)."""
    return GainSchedule().model_dump(mode="json")
