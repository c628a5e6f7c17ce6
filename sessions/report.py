"""The session report's content, gathered: what was done, in what order, with what result.

`build_report` gathers everything from the store and the recordings (subject code and
anthropometrics, session, protocol and order, Table IV and Table V analogues, one Fig. 6
analogue per condition, each trial's gain snapshot, the suggested gains applied, the audit log
and the safety events) into a `Report`; ``progress(fraction, what)`` is called as the build goes,
for the dashboard's progress bar. `sessions.report_content` says it in words and tables (the
first page a clinical summary for a doctor, the data pages after it), `sessions.report_html`
and `sessions.report_pdf` render it, each in ``lang`` (`sessions.report_text`: ``"en"`` or ``"de"``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .analysis import (
    AnalysisOptions,
    TrialAnalysis,
    analyse_trial,
    curve_stats,
    delta_pct,
    humrac_shares,
    normative_band,
    reference_failed,
)
from .clinic import Clinic
from .figures import HEIGHT as _FIG_H
from .figures import WIDTH as _FIG_W
from .instruments import fill, load_instruments
from .models import Trial
from .protocol import MODE_LABELS, plan_from_json
from .recording import Recording, RecordingError, read_recording
from .report_events import (
    end_settings,
    recorded_safety,
    trial_marks,
)
from .tuning import TuningJobs

if TYPE_CHECKING:

    from .analysis import NormativeBand
    from .instruments import Instrument
    from .models import Response, SafetyEvent
    from .protocol import Condition, Plan
    from .store import AuditEntry
    from .tuning import TuningJob, TuningUse

Progress = Callable[[float, str], None]
FIG_ASPECT = _FIG_H / _FIG_W


def no_progress(_f: float, _what: str) -> None:
    """Ignore progress."""


@dataclass
class TrialResult:
    """One trial with its recording's state and its analysis."""

    trial: Trial
    recording: Recording | None
    recording_error: str
    analysis: TrialAnalysis | None
    safety: list[dict[str, Any]]
    marks: dict[str, int]
    falls: int | None = None      # falls of the simulated patient in the trial; None: no patient
    humrac: dict | None = None    # `sessions.analysis.humrac_shares` of the trial; None: HuMRAC off throughout
    reference: str = "recorded"   # the reference its analysis used (normative when the recorded one failed)


@dataclass
class Report:
    """Everything a rendered report shows (see `build_report`)."""

    generated_at: float
    software: str
    subject: dict[str, Any]
    session: dict[str, Any]
    plan: Plan
    options: AnalysisOptions
    normative: NormativeBand
    trials: list[TrialResult]
    table_iv: list[dict[str, Any]]
    table_v: list[dict[str, Any]]
    figures: list[dict[str, Any]]
    audit: list[AuditEntry]
    safety: list[SafetyEvent]
    instrument_titles: dict[str, str]
    end: tuple[dict[str, Any], bool | None, str, Any]
    suggestions: list[tuple[TuningJob, TuningUse]] = field(default_factory=list)   # applied, oldest first


def _version() -> str:
    try:
        return f"kneetune {metadata.version('kneetune')}"
    except metadata.PackageNotFoundError:
        return "kneetune (not installed)"


def patient_falls(records: np.ndarray) -> int | None:
    """Falls of the simulated patient within a recording (rises of its cumulative ``falls``).

    None when the recording has no simulated patient: a plant that senses no body (the
    hardware: ``contacts`` is -1 throughout) or a file from before the field existed.
    """
    names = records.dtype.names or ()
    if "falls" not in names or not len(records) or (records["contacts"] < 0).all():
        return None
    return int(np.clip(np.diff(records["falls"]), 0, None).sum())


def build_report(clinic: Clinic, session_id: int, data_dir: str | Path,
                 options: AnalysisOptions | None = None, progress: Progress = no_progress) -> Report:
    """Collect and analyse one session.

    Parameters
    ----------
    clinic : Clinic
    session_id : int
    data_dir : Path
        Where the recordings are (``trial.recording`` is relative to it).
    options : AnalysisOptions
    progress : callable
        ``progress(fraction 0..1, what)``; the browser translates each ``what`` (web/messages.js, jobSteps).
    """
    opt = options or AnalysisOptions()
    sess = clinic.session(session_id)
    subj = clinic.subject(sess.subject_id)
    plan = plan_from_json(sess.plan)
    trials = clinic.trials(session_id)
    band = normative_band(plan.protocol.speed_m_s, subj.height_m)
    progress(0.02, "reading the session")
    results: list[TrialResult] = []
    for i, t in enumerate(trials):
        progress(0.05 + 0.75 * i / max(1, len(trials)), f"analysing trial {t.id}")
        results.append(_trial_result(t, Path(data_dir), opt, band))
    normative_opt = dataclasses.replace(opt, reference="normative")
    progress(0.8, "tables")
    # The latest done trial of each walk step counts.
    by_step: dict[int, TrialResult] = {}
    for r in results:
        if r.trial.status == "done":
            by_step[r.trial.step_index] = r
    table_iv, figures = [], []
    for c in plan.protocol.conditions:
        pair = {s.slot: by_step[s.index] for s in plan.steps
                if s.kind == "walk" and s.condition == c.label and s.index in by_step}
        # HuMRAC's recorded reference (the CLME estimate) can be invalid for most of each stride:
        # then both walks of the condition are measured against the normative band instead, and the
        # report says so (a Delta between two different references would mean nothing)
        fallback = opt.reference == "recorded" and any(reference_failed(v.analysis) for v in pair.values())
        if fallback:
            for v in pair.values():
                if v.recording is not None:
                    v.analysis = analyse_trial(v.recording.records, normative_opt, band)
                    v.reference = "normative"
        row = _table_iv_row(c, pair)
        row["fallback"] = fallback
        row["invalid_pct"] = max((100 * (v.humrac["fading"] + v.humrac["faded"]) for v in pair.values() if v.humrac),
                                 default=None)
        table_iv.append(row)
        figures.append({"condition": c.label, "curves": _fig6_curves(c, pair)})
    instruments = load_instruments(Path(data_dir))
    table_v = []
    for resp in clinic.responses(session_id):
        inst = instruments.get((resp.instrument_id, resp.instrument_version))
        table_v.append(_table_v_row(resp, inst))
    order = [c.label for c in plan.protocol.conditions]
    table_v.sort(key=lambda r: order.index(r["condition"]) if r["condition"] in order else len(order))
    progress(0.9, "audit log")
    audit = clinic.audit_for_session(session_id)
    safety = clinic.safety_events(session_id)
    for r in results:
        r.marks = trial_marks(r.trial, safety, audit, r.safety)
    progress(1.0, "done")
    return Report(time.time(), _version(), subj.model_dump(), sess.model_dump(exclude={"plan"}), plan, opt, band,
                  results, table_iv, table_v, figures, audit, safety,
                  {f"{k[0]} v{k[1]}": v.title for k, v in instruments.items()}, end_settings(trials, audit),
                  TuningJobs(clinic.store).uses(session_id))


def _trial_result(t: Trial, data_dir: Path, opt: AnalysisOptions, band: NormativeBand) -> TrialResult:
    """One trial read and analysed; a missing or unreadable recording is named in ``error``."""
    rec, err, an, flags, falls, hum = None, "", None, [], None, None
    try:
        rec = read_recording(data_dir / t.recording)
        an = analyse_trial(rec.records, opt, band)
        flags = recorded_safety(rec.records)
        falls = patient_falls(rec.records)
        hum = humrac_shares(rec.records)
    except FileNotFoundError:
        err = "missing"
    except RecordingError as exc:
        err = str(exc)
    return TrialResult(t, rec, err, an, flags, {}, falls, hum, opt.reference)


def _table_iv_row(c: Condition, pair: dict[int, TrialResult]) -> dict[str, Any]:
    """A condition's Table IV row from its done trials by slot (1, 2)."""
    sums = {k: (v.analysis.summary() if v.analysis else None) for k, v in pair.items()}
    m1 = sums.get(1) or {}
    m2 = sums.get(2) or {}
    return {"condition": c.label, "mode_1": c.modes[0], "mode_2": c.modes[1],
            "rmse_1": m1.get("rmse_mean_deg"), "sd_1": m1.get("rmse_sd_deg"), "n_1": m1.get("n_strides"),
            "rmse_2": m2.get("rmse_mean_deg"), "sd_2": m2.get("rmse_sd_deg"), "n_2": m2.get("n_strides"),
            "delta_pct": delta_pct(m1.get("rmse_mean_deg"), m2.get("rmse_mean_deg")),
            "trial_1": pair[1].trial.id if 1 in pair else None,
            "trial_2": pair[2].trial.id if 2 in pair else None}


def _fig6_curves(c: Condition, pair: dict[int, TrialResult]) -> dict[int, dict[str, Any]]:
    """A condition's Fig. 6 curves by slot: mean and SD of the knee angle, the reference, the toe-off, %."""
    curves = {}
    for slot, r in pair.items():
        if r.analysis is not None and r.analysis.n_strides:
            mean, sd = curve_stats(r.analysis.knee_cycles_deg)
            rmean, _ = curve_stats(r.analysis.reference_cycles_deg)
            curves[slot] = {"mode": c.modes[slot - 1], "mean": mean, "sd": sd, "ref": rmean,
                            "toe_off_pct": float(r.analysis.stance_pct.mean())}
    return curves


def _table_v_row(resp: Response, inst: Instrument | None) -> dict[str, Any]:
    """One response as a Table V row: A as 'mode 1 vs mode 2', B, C, D as the preferred mode."""
    a = resp.answers
    reversed_ = list(resp.presented) == [resp.mode_2, resp.mode_1]
    row = {"condition": resp.condition, "mode_1": resp.mode_1, "mode_2": resp.mode_2,
           "instrument": f"{resp.instrument_id} v{resp.instrument_version}", "presented": list(resp.presented),
           "reversed": reversed_, "answers": a, "response_id": resp.id, "entered_by": resp.entered_by,
           "labels": {k: fill(inst.item(k).label(v) if inst and k in {i.id for i in inst.items} else str(v),
                                  MODE_LABELS.get(resp.presented[0], "?"), MODE_LABELS.get(resp.presented[-1], "?"))
                      for k, v in a.items()}}
    if resp.instrument_id == "pagel2017-table5":
        first, second = a.get("A1"), a.get("A2")
        a_1, a_2 = (second, first) if reversed_ else (first, second)
        row["A"] = "n/a" if a_1 is None and a_2 is None else f"{na(a_1)} vs {na(a_2)}"
        row["B"] = na(a.get("B")) if "B" in a else "-"
        c = a.get("C")
        row["C"] = na(c) if not reversed_ or c is None else f"{6 - c}*"
        d: Any = a.get("D")   # the raw answer, None included
        row["D"] = {"first": MODE_LABELS.get(resp.presented[0]), "second": MODE_LABELS.get(resp.presented[1]),
                    "none": "no preference"}.get(d, "n/a")
        row["preferred"] = {"first": resp.presented[0], "second": resp.presented[1], "none": "none"}.get(d)
    return row


def na(v: object) -> str:
    return "n/a" if v is None else str(v)
