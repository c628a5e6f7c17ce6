"""The session report: what was done, in what order, with what result; as HTML and PDF.

`build_report` gathers everything from the store and the recordings (subject code and
anthropometrics, session, protocol and order, Table IV and Table V analogues, one Fig. 6
analogue per condition, each trial's gain snapshot, the suggested gains applied, the audit log
and the safety events); `render_html` writes one self-contained file (inline CSS and SVG, no external reference) and
`render_pdf` a PDF (fpdf2; the figures of `sessions.figures`, drawn as vectors; text in DejaVu
Sans, the TrueType font matplotlib ships, so θ, Δ, ° and umlauts print). ``progress(fraction,
what)`` is called as the build goes, for the dashboard's progress bar.

The first page is a clinical summary for a doctor (who, when, what was tested, the result per
condition in words and numbers, the settings the session ended with against Table I, marked
trials, suggested gains used, safety, notes, and a SIMULATED mark when the knee was the simulator);
the data pages follow. Both renderers take ``lang`` (`sessions.report_text`: ``"en"`` or ``"de"``).
"""

from __future__ import annotations

import dataclasses
import datetime
import html
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .analysis import (
    HUMRAC_KINDS,
    AnalysisOptions,
    TrialAnalysis,
    analyse_trial,
    curve_stats,
    delta_pct,
    humrac_shares,
    normative_band,
    reference_failed,
)
from .figures import HEIGHT as _FIG_H
from .figures import WIDTH as _FIG_W
from .figures import draw_pdf, fig6_primitives, to_svg
from .instruments import fill, load_instruments
from .models import Trial
from .protocol import MODE_LABELS, plan_from_json
from .recording import Recording, RecordingError, read_recording
from .records import Records
from .report_events import (
    ESTOP_KINDS,
    GAIN_FIELDS,
    action_label,
    describe_change,
    end_settings,
    flags_of_detail,
    recorded_safety,
    safety_kind,
    schedule_diff,
    table_i,
    trial_marks,
    trial_of,
)
from .report_suggestions import suggestion_headers, suggestion_rows, suggestions_summary
from .report_text import Texts
from .tuning import TuningJobs

if TYPE_CHECKING:
    from fpdf import FPDF

    from .analysis import NormativeBand
    from .figures import Prim
    from .instruments import Instrument
    from .models import Response, SafetyEvent
    from .protocol import Condition, Plan
    from .store import AuditEntry
    from .tuning import TuningJob, TuningUse

Progress = Callable[[float, str], None]
FIG_ASPECT = _FIG_H / _FIG_W


def _no_progress(_f: float, _what: str) -> None:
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


def build_report(records: Records, session_id: int, data_dir: str | Path,
                 options: AnalysisOptions | None = None, progress: Progress = _no_progress) -> Report:
    """Collect and analyse one session.

    Parameters
    ----------
    records : Records
    session_id : int
    data_dir : Path
        Where the recordings are (``trial.recording`` is relative to it).
    options : AnalysisOptions
    progress : callable
        ``progress(fraction 0..1, what)``; the browser translates each ``what`` (web/messages.js, jobSteps).
    """
    opt = options or AnalysisOptions()
    sess = records.session(session_id)
    subj = records.subject(sess.subject_id)
    plan = plan_from_json(sess.plan)
    trials = records.trials(session_id)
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
    for resp in records.responses(session_id):
        inst = instruments.get((resp.instrument_id, resp.instrument_version))
        table_v.append(_table_v_row(resp, inst))
    order = [c.label for c in plan.protocol.conditions]
    table_v.sort(key=lambda r: order.index(r["condition"]) if r["condition"] in order else len(order))
    progress(0.9, "audit log")
    audit = records.audit_for_session(session_id)
    safety = records.safety_events(session_id)
    for r in results:
        r.marks = trial_marks(r.trial, safety, audit, r.safety)
    progress(1.0, "done")
    return Report(time.time(), _version(), subj.model_dump(), sess.model_dump(exclude={"plan"}), plan, opt, band,
                  results, table_iv, table_v, figures, audit, safety,
                  {f"{k[0]} v{k[1]}": v.title for k, v in instruments.items()}, end_settings(trials, audit),
                  TuningJobs(records.store).uses(session_id))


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
        row["A"] = "n/a" if a_1 is None and a_2 is None else f"{_na(a_1)} vs {_na(a_2)}"
        row["B"] = _na(a.get("B")) if "B" in a else "-"
        c = a.get("C")
        row["C"] = _na(c) if not reversed_ or c is None else f"{6 - c}*"
        d: Any = a.get("D")   # the raw answer, None included
        row["D"] = {"first": MODE_LABELS.get(resp.presented[0]), "second": MODE_LABELS.get(resp.presented[1]),
                    "none": "no preference"}.get(d, "n/a")
        row["preferred"] = {"first": resp.presented[0], "second": resp.presented[1], "none": "none"}.get(d)
    return row


def _na(v: object) -> str:
    return "n/a" if v is None else str(v)


# -- the words of each part, shared by HTML and PDF --------------------------------------------
def _mode(m: str | None) -> str:
    return MODE_LABELS.get(m, "-") if m else "-"


def _rmse_cell(row: dict[str, Any], k: int, tx: Texts) -> str:
    if row[f"rmse_{k}"] is None:
        return "-"
    return f"{tx.num(row[f'rmse_{k}'])} ({tx.num(row[f'sd_{k}'])}), n\u00a0=\u00a0{row[f'n_{k}']}"


def _preferred(rep: Report, condition: str, tx: Texts) -> str:
    rows = [r for r in rep.table_v if r["condition"] == condition]
    if not rows or "preferred" not in rows[-1]:
        return tx("res_not_asked")
    p = rows[-1]["preferred"]
    return tx("res_no_pref") if p == "none" else _mode(p) if p else tx("na")


def _result_words(row: dict[str, Any], tx: Texts) -> str:
    words = _comparison_words(row, tx)
    if row.get("fallback"):
        return tx("res_fallback", pct=tx.num(row["invalid_pct"], 0)) + " " + words
    return words


def _comparison_words(row: dict[str, Any], tx: Texts) -> str:
    m1, m2 = _mode(row["mode_1"]), _mode(row["mode_2"])
    if row["rmse_1"] is None or row["rmse_2"] is None:
        return tx("res_missing", what=", ".join(m for m, k in ((m1, 1), (m2, 2)) if row[f"rmse_{k}"] is None))
    d = row["delta_pct"]
    if d is None or abs(d) < 1.0:
        return tx("res_same", m1=m1, m2=m2)
    better, worse = (m2, m1) if d < 0 else (m1, m2)
    lo, hi = sorted((row["rmse_1"], row["rmse_2"]))
    return tx("res_closer", better=better, worse=worse, pct=tx.num(100 * (hi - lo) / hi, 0))


def _trial_list(ids: list[int]) -> str:
    return ", ".join(str(i) for i in ids)


def _session_when(rep: Report, tx: Texts) -> str:
    ss = rep.session
    if ss["closed_at"] is None:
        return tx("when_open", day=tx.day(ss["started_at"]), start=tx.clock(ss["started_at"])[:5])
    return tx("when_value", day=tx.day(ss["started_at"]), start=tx.clock(ss["started_at"])[:5],
              end=tx.clock(ss["closed_at"])[:5], minutes=round((ss["closed_at"] - ss["started_at"]) / 60))


def _ended_early(rep: Report, tx: Texts) -> list[tuple[str, str]]:
    """The summary line of a session closed before every step was done: why, and the steps left."""
    e = next((a for a in rep.audit if a.action == "session.close" and "ended early" in (a.detail or "")), None)
    if e is None:
        return []
    steps = e.detail.partition("steps not done: ")[2]
    return [(tx("ended_early"), tx("ended_early_value", reason=e.reason or tx("na"), steps=steps,
                                   who=e.user_name, when=tx.when(e.at)))]


def _order(p: Plan, tx: Texts) -> str:
    return (tx("order_random", seed=p.seed) if p.randomised else tx("order_listed")) + "; " + \
        (tx("blinded") if p.blinded else tx("not_blinded"))


#: Flags of the limiters that work on most strides at Table I (the dashboard sets them against the schedule's
#: baseline): counted per stride and listed after the events that are not routine (falls, e-stops, stale data).
ROUTINE_FLAGS = ("SATURATED", "RATE_LIMITED", "WALL", "ADAPTIVE_LIMITED", "REFERENCE_INVALID")


def _safety_counts(rep: Report, tx: Texts) -> str:
    """The session's safety events counted by kind, with the trials they happened in; the routine limiters
    last, each with its rate per analysed stride of the session."""
    seen: dict[str, list] = {}
    routine = {tx(f"ev_{f}") for f in ROUTINE_FLAGS}
    latched = {r.trial.id for r in rep.trials if any(f["flag"] == "ESTOP" for f in r.safety)}
    for r in rep.trials:
        for f in r.safety:
            seen.setdefault(tx(f"ev_{f['flag']}"), []).append((r.trial.id, f["episodes"]))
    for e in rep.safety:
        kind = safety_kind(e)
        if kind == "safety flags" or (kind in ESTOP_KINDS and e.trial_id in latched) or \
                (kind == "fall" and any(r.trial.id == e.trial_id and r.recording is not None for r in rep.trials)):
            continue   # the recording's flags (and its e-stop latch) are counted above, by name
        name = tx(f"kind_{kind}") if tx.has(f"kind_{kind}") else kind
        seen.setdefault(name, []).append((e.trial_id, 1))
    strides = sum(r.analysis.n_strides for r in rep.trials if r.analysis is not None)
    parts = []
    for name, hits in sorted(seen.items(), key=lambda kv: kv[0] in routine):
        n = sum(k for _, k in hits)
        trials = sorted({t for t, _ in hits if t is not None})
        notes = [tx("per_stride", rate=tx.num(n / strides, 1))] if name in routine and strides else []
        notes += [f"{tx('h_trials' if len(trials) > 1 else 'h_trial')} {_trial_list(trials)}"] if trials else []
        parts.append(f"{name} ×{tx.count(n)}" + (f" ({'; '.join(notes)})" if notes else ""))
    return "; ".join(parts) if parts else tx("safety_none")


def _summary(rep: Report, tx: Texts) -> dict[str, Any]:
    """The first page: key-value lines, the result table, the Table I differences, the notes."""
    s, ss, p = rep.subject, rep.session, rep.plan
    kv = [(tx("who"), tx("who_value", code=s["code"], height=tx.num(s["height_m"]), mass=tx.num(s["mass_kg"], 1),
                         side=tx(f"side_{s['prosthetic_side']}"), level=s["amputation_level"])),
          (tx("when_label"), _session_when(rep, tx)),
          *_ended_early(rep, tx),
          (tx("therapist"), ss["therapist"]),
          (tx("plant"), plant_words(ss["plant"], tx)),
          (tx("tested"), tx("tested_value",
                            protocol=f"{p.protocol.title_in(tx.lang)} ({p.protocol.id} v{p.protocol.version})",
                            n=len(p.protocol.conditions), min_s=tx.num(p.protocol.mode_min_s, 0),
                            speed=tx.num(p.protocol.speed_m_s), order=_order(p, tx)))]
    results = [[_condition_cell(r, tx), _mode(r["mode_1"]), _rmse_cell(r, 1, tx), _mode(r["mode_2"]),
                _rmse_cell(r, 2, tx),
                "-" if r["delta_pct"] is None else f"{tx.num(r['delta_pct'], 1, signed=True)} %",
                _preferred(rep, r["condition"], tx), _result_words(r, tx)] for r in rep.table_iv]
    sched, humrac, source, ref = rep.end
    src = {"change": lambda: tx("settings_src_change", when=tx.when(ref)),
           "trial": lambda: tx("settings_src_trial", trial=ref),
           "default": lambda: tx("settings_src_default")}[source]()
    settings = tx("settings_value", version=sched.get("version", "?"), impedance=_mode(sched.get("impedance")),
                  humrac="-" if humrac is None else tx("on") if humrac else tx("off"), source=src)
    diffs = schedule_diff(table_i(), sched, tx, impedance=False)
    estops = [r.trial.id for r in rep.trials if r.marks.get("estop")]
    changed = [r.trial.id for r in rep.trials if r.marks.get("gain_changes")]
    marks = "; ".join(([tx("marks_estop", trials=_trial_list(estops))] if estops else [])
                      + ([tx("marks_gains", trials=_trial_list(changed))] if changed else [])) or tx("marks_none")
    return {"kv": kv, "results": results, "settings": settings, "diffs": diffs, "marks": marks,
            "safety": _safety_counts(rep, tx), "suggestions": suggestions_summary(rep.suggestions, tx),
            "notes": [(_notes_title(tx("notes_session"), ss, tx), ss.get("notes") or ""),
                      (_notes_title(tx("notes_subject"), s, tx), s.get("notes") or "")]}


def _notes_title(title: str, rec: dict[str, Any], tx: Texts) -> str:
    if rec.get("notes_updated_by"):
        return f"{title} ({tx('notes_edited', who=rec['notes_updated_by'], when=tx.when(rec['notes_updated_at']))})"
    return title


def _result_headers(tx: Texts) -> list[str]:
    return [tx("res_condition"), tx("h_mode_1"), tx("res_rmse"), tx("h_mode_2"), tx("res_rmse"), tx("res_change"),
            tx("res_preferred"), tx("res_words")]


def _simulated(plant: str) -> bool:
    return plant.split(":")[0] == "sim"


def plant_words(plant: str, tx: Texts) -> str:
    """What a session's knee was, from its stored plant (``sim:patient:S1``, ``sim:replay``,
    ``hardware:profile:NAME``; plain ``sim`` or ``hardware`` from before the detail was stored)."""
    kind, _, detail = plant.partition(":")
    what, _, name = detail.partition(":")
    if kind == "sim" and what == "patient" and name:
        # MuJoCo: imported only for a report that needs the body
        from controller.sim.patient import SUBJECTS

        height_m, mass_kg = SUBJECTS.get(name, (None, None))
        body = tx("plant_body", subject=name, height=tx.num(height_m), mass=tx.num(mass_kg, 0)) if height_m \
            else name
        return tx("plant_patient", body=body)
    if kind == "sim":
        return tx("plant_replay") if what == "replay" else tx("plant_sim")
    return tx("plant_profile", profile=name) if what == "profile" and name else tx("plant_hardware")


def _condition_cell(row: dict[str, Any], tx: Texts) -> str:
    return f"{row['condition']} ({tx('ref_normative')})" if row.get("fallback") else row["condition"]


def _humrac_cell(r: TrialResult, tx: Texts) -> str:
    """What HuMRAC did in the trial, as shares of its time ("-": off throughout)."""
    if r.humrac is None:
        return "-"
    return ", ".join(f"{tx(f'humrac_{k}')} {tx.num(100 * r.humrac[k], 0)} %" for k in HUMRAC_KINDS
                     if r.humrac[k] >= 0.005)


def _rmse_of(r: TrialResult, sm: dict[str, Any], tx: Texts, reference: str) -> str:
    """The trial's mean RMSE, with its reference named where it is not the report's."""
    v = tx.num(sm.get("rmse_mean_deg"))
    if r.reference == reference or sm.get("rmse_mean_deg") is None:
        return v
    return f"{v} ({tx(f'ref_{r.reference}')})"


def _marks_cell(r: TrialResult, tx: Texts) -> str:
    out = []
    if r.marks.get("estop"):
        out.append(tx("mark_estop"))
    if r.marks.get("gain_changes"):
        out.append(tx("mark_gains", n=r.marks["gain_changes"]))
    return ", ".join(out)


def _recording_cell(r: TrialResult, tx: Texts) -> str:
    rec = r.recording
    if rec is None:
        return tx("rec_missing") if r.recording_error == "missing" else r.recording_error
    out = [tx("rec_complete") if rec.complete else tx("rec_cut")]
    if rec.torn_tail_bytes:
        out.append(tx("rec_torn", n=rec.torn_tail_bytes))
    if rec.lost_total:
        out.append(tx("rec_lost", n=tx.count(int(rec.lost_total))))
    return "; ".join(out)


def _estop_words(f: dict[str, Any], tx: Texts) -> str:
    """What an e-stop latch in a recording did: reset and walked on, or still latched at the end."""
    first = tx.num(f["first_s"], 1)
    if f["episodes"] == 1 and f["at_end"]:
        return tx("estop_held", first=first)
    if f["episodes"] == 1:
        return tx("estop_walked_on", first=first, held=tx.num(f["first_for_s"], 1))
    return tx("estop_many", n=tx.count(f["episodes"]), first=first,
              end=tx("estop_end_held") if f["at_end"] else tx("estop_end_reset"))


def _safety_rows(rep: Report, tx: Texts) -> list[list[str]]:
    """Stored safety events and each trial's recorded flags, by name, oldest first."""
    rows = []
    recorded = {r.trial.id: r for r in rep.trials if r.recording is not None}
    latched = {r.trial.id for r in rep.trials if any(f["flag"] == "ESTOP" for f in r.safety)}
    for e in rep.safety:
        kind = safety_kind(e)
        name = tx(f"kind_{kind}") if tx.has(f"kind_{kind}") else kind
        if (kind in ESTOP_KINDS and e.trial_id in latched) or (kind == "fall" and e.trial_id in recorded):
            continue   # told from the recording below: when, and whether the latch was reset
        if kind == "safety flags":
            if e.trial_id in recorded:
                continue   # listed flag by flag from the recording below
            rows.append((e.at, [tx.when(e.at), e.trial_id or "-", name, "",
                                ", ".join(tx(f"ev_{f}") for f in flags_of_detail(e.detail))]))
            continue
        detail = "" if kind in ("estop during trial", "estop latched", "recording cut") else e.detail
        rows.append((e.at, [tx.when(e.at), e.trial_id or "-", name, "1", detail]))
    for tid, r in recorded.items():
        for f in r.safety:
            if f["flag"] == "FALL":   # each fall on its own row, at its time
                rows += [(r.trial.started_at + t, [tx.when(r.trial.started_at + t), tid, tx("ev_FALL"), "1",
                                                   tx("fall_row", at=tx.num(t, 1))]) for t in f["starts_s"]]
                continue
            at = r.trial.started_at + f["first_s"]
            rows.append((at, [tx.when(at), tid, tx(f"ev_{f['flag']}"), tx.count(f["episodes"]),
                              _estop_words(f, tx) if f["flag"] == "ESTOP" else
                              tx("safety_row_rec", episodes=tx.count(f["episodes"]), ms=tx.count(f["ticks"]),
                                 first=tx.num(f["first_s"], 1))]))
    rows.sort(key=lambda x: x[0])
    return [[str(c) for c in r] for _, r in rows]


def _sections(rep: Report, tx: Texts) -> list[tuple[str, list[str], list[list[str]]]]:
    """The data pages' tables as (title, headers, rows): shared by HTML and PDF."""
    s, p, ss = rep.subject, rep.plan, rep.session
    out = []
    out.append((tx("sec_subject"), [tx("h_code"), tx("h_height"), tx("h_mass"), tx("h_side"), tx("h_level")],
                [[s["code"], tx.num(s["height_m"]), tx.num(s["mass_kg"], 1), tx(f"side_{s['prosthetic_side']}"),
                  s["amputation_level"]]]))
    out.append((tx("sec_session"), [tx("h_session"), tx("h_started"), tx("h_closed"), tx("h_therapist"),
                                    tx("h_plant"), tx("h_protocol"), tx("h_order")],
                [[ss["id"], tx.when(ss["started_at"]), tx.when(ss["closed_at"]), ss["therapist"],
                  plant_words(ss["plant"], tx),
                  f"{p.protocol.id} v{p.protocol.version}", _order(p, tx)]]))
    rows = []
    trial_of_step: dict[int, list[int]] = {}
    for r in rep.trials:
        trial_of_step.setdefault(r.trial.step_index, []).append(r.trial.id)
    for st in p.steps:
        what = (tx("walk_slot", mode=_mode(st.mode), slot=st.slot) if st.kind == "walk" and st.slot
                else tx("walk_fam", mode=_mode(st.mode)) if st.kind == "walk" else tx("questionnaire"))
        rows.append([st.index + 1, st.condition, what, tx.num(st.min_duration_s, 0) if st.kind == "walk" else "",
                     _trial_list(trial_of_step.get(st.index, []))])
    out.append((tx("sec_protocol", title=p.protocol.title_in(tx.lang)),
                [tx("h_step"), tx("h_condition"), tx("h_what"), tx("h_min_s"), tx("h_trials")], rows))
    out.append((tx("sec_table_iv", reference=tx(f"ref_{rep.options.reference}"), rate=tx.num(rep.options.rate_hz, 0)),
                [tx("h_condition"), tx("h_mode_1"), tx("h_rmse_1"), tx("h_mode_2"), tx("h_rmse_2"), tx("h_delta")],
                [[_condition_cell(r, tx), _mode(r["mode_1"]), _rmse_cell(r, 1, tx), _mode(r["mode_2"]),
                  _rmse_cell(r, 2, tx), "-" if r["delta_pct"] is None else tx.num(r["delta_pct"], 2, signed=True)]
                 for r in rep.table_iv]))
    v_rows = []
    for row in rep.table_v:
        pair = f"{_mode(row['mode_1'])} vs {_mode(row['mode_2'])}"
        walked = tx("then").join(_mode(m) for m in row["presented"])
        if "A" in row:
            d = row.get("preferred")
            v_rows.append([pair, row["A"].replace("n/a", tx("na")), row["B"].replace("n/a", tx("na")),
                           row["C"].replace("n/a", tx("na")),
                           tx("res_no_pref") if d == "none" else _mode(d) if d else tx("na"), walked,
                           row["instrument"]])
        else:
            v_rows.append([pair, "; ".join(f"{k}: {v}" for k, v in row["labels"].items()), "", "", "", walked,
                           row["instrument"]])
    out.append((tx("sec_table_v"), [tx("h_pair"), "A", "B", "C", "D", tx("h_walked"), tx("h_instrument")], v_rows))
    t_rows = []
    for r in rep.trials:
        t = r.trial
        sm = r.analysis.summary() if r.analysis else {}
        t_rows.append([t.id, t.condition, t.slot or "F", _mode(t.control_mode), tx.when(t.started_at),
                       "-" if t.ended_at is None else tx.num(t.ended_at - t.started_at, 1), tx(f"status_{t.status}"),
                       tx.count(len(r.recording.records)) if r.recording is not None else "0",
                       sm.get("n_strides", "-"), _rmse_of(r, sm, tx, rep.options.reference), _humrac_cell(r, tx),
                       _marks_cell(r, tx), "-" if r.falls is None else r.falls, _recording_cell(r, tx)])
    out.append((tx("sec_trials"), [tx("h_trial"), tx("h_cond"), tx("h_slot"), tx("h_control_mode"), tx("h_started"),
                                   tx("h_duration"), tx("h_status"), tx("h_samples"), tx("h_strides"), tx("h_rmse"),
                                   tx("h_humrac"), tx("h_marks"), tx("h_falls"), tx("h_recording")], t_rows))
    g_rows = []
    for r in rep.trials:
        sch = r.trial.schedule
        for k in (1, 2, 3, 4):
            g = sch[f"state{k}"]
            g_rows.append([r.trial.id, f"v{sch['version']} {_mode(sch['impedance'])}", f"{k} {tx(f'state_{k}')}"]
                          + [tx.num(g[f], 3 if f.startswith(("K", "B", "k_", "b_")) else 1)
                             if isinstance(g.get(f), int | float) else "-" for f in GAIN_FIELDS])
    out.append((tx("sec_gains"), [tx("h_trial"), tx("h_schedule"), tx("h_state"), *[tx(f"g_{f}") for f in GAIN_FIELDS]],
                g_rows))
    out.append((tx("sec_suggestions"), suggestion_headers(tx),
                suggestion_rows(rep.suggestions, rep.audit, tx) or [["-", tx("suggest_none"), *[""] * 7]]))
    out.append((tx("sec_safety"), [tx("h_at"), tx("h_trial"), tx("h_event"), tx("h_count"), tx("h_detail")],
                _safety_rows(rep, tx) or [["-", "-", tx("safety_none"), "", ""]]))
    out.append((tx("sec_audit"), ["#", tx("h_at"), tx("h_who"), tx("h_what"), tx("h_trial"), tx("h_change"),
                                  tx("h_applied"), tx("h_reason")],
                [[e.id, tx.when(e.at), e.user_name, action_label(e.action, tx),
                  trial_of(e.detail) or _trial_at(rep, e.at),
                  describe_change(e, tx) + ("" if e.applied or not e.detail else f" ({e.detail})"),
                  tx("yes") if e.applied else tx("no"), e.reason] for e in rep.audit]))
    return [(title, headers, [[str(c) for c in row] for row in rows]) for title, headers, rows in out]


def _trial_at(rep: Report, at: float) -> int | str:
    """The trial running at ``at`` (its id), or ``""``."""
    return next((r.trial.id for r in rep.trials if r.trial.started_at < at <= (r.trial.ended_at or float("inf"))),
                "")


def _method_note(rep: Report, tx: Texts) -> str:
    nb = rep.normative
    return tx("method", rate=tx.num(rep.options.rate_hz, 0), reference_words=tx(f"ref_words_{rep.options.reference}"),
              band=nb.band, v_star=tx.num(nb.v_star, 3), speed=tx.num(rep.plan.protocol.speed_m_s))


def figure_prims(rep: Report, fig: dict[str, Any], tx: Texts | None = None) -> list[Prim]:
    """Fig. 6 analogue of one condition (`sessions.figures`): knee angle mean ± SD per mode over the
    gait cycle, the normative ±1 SD band (grey), the mean recorded reference (dashed), toe off."""
    tx = tx or Texts()
    labels = {k: tx(f"fig_{k}") for k in ("condition", "band", "mode", "reference", "x", "y")}
    return fig6_primitives(fig["condition"], fig["curves"], rep.normative, MODE_LABELS, labels)


# -- HTML ---------------------------------------------------------------------------------------
_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:2em auto;max-width:72em;padding:0 1em;color:#111}
h1{font-size:1.5em;margin-bottom:.1em}h2{font-size:1.2em;border-bottom:1px solid #999;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left}
th{background:#eee;hyphens:none;word-break:keep-all;overflow-wrap:normal}.warn{color:#a00}
.small{font-size:.85em;color:#444}svg{max-width:100%;height:auto}
.sim{border:3px solid #b00;color:#b00;font-weight:bold;padding:.4em .8em;margin:.6em 0;font-size:1.1em}
.kv th{width:9em;background:#f6f6f6}.notes{white-space:pre-wrap;border:1px solid #ccc;padding:.4em .6em}
.summary{page-break-after:always;break-after:page}
.results{width:100%;font-size:.92em}.results td:last-child{min-width:14em}
"""


def _esc(v: object) -> str:
    return html.escape("" if v is None else str(v))


def _table(headers: list[str], rows: list[list[str]], cls: str = "") -> str:
    h = "".join(f"<th>{_esc(x)}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _html_summary(rep: Report, tx: Texts) -> list[str]:
    sm = _summary(rep, tx)
    parts = ['<section class="summary">', f"<h2>{_esc(tx('summary'))}</h2>"]
    if _simulated(rep.session["plant"]):
        parts.append(f'<p class="sim">{_esc(tx("simulated"))}: {_esc(tx("simulated_note"))}</p>')
    parts.append('<table class="kv">' + "".join(f"<tr><th>{_esc(k)}</th><td>{_esc(v)}</td></tr>"
                                                for k, v in sm["kv"]) + "</table>")
    parts.append(f"<h3>{_esc(tx('results'))}</h3>")
    parts.append(_table(_result_headers(tx), sm["results"], "results"))
    parts.append(f"<h3>{_esc(tx('settings'))}</h3><p>{_esc(sm['settings'])}</p>")
    parts.append(f"<p><b>{_esc(tx('vs_table_i'))}:</b> " + (
        "</p><ul>" + "".join(f"<li>{_esc(d)}</li>" for d in sm["diffs"]) + "</ul>" if sm["diffs"]
        else f"{_esc(tx('as_table_i'))}</p>"))
    parts.append(f"<p><b>{_esc(tx('marks'))}:</b> {_esc(sm['marks'])}</p>")
    parts.append(f"<p><b>{_esc(tx('suggestions'))}:</b> {_esc(sm['suggestions'])}</p>")
    parts.append(f"<p><b>{_esc(tx('safety_summary'))}:</b> {_esc(sm['safety'])}</p>")
    for title, text in sm["notes"]:
        parts.append(f"<h3>{_esc(title)}</h3><div class=notes>{_esc(text or tx('notes_empty'))}</div>")
    parts.append("</section>")
    return parts


def render_html(rep: Report, progress: Progress = _no_progress, lang: str = "en") -> str:
    """The report as one self-contained HTML document (inline CSS and SVG), in ``lang``."""
    tx = Texts(lang)
    secs = _sections(rep, tx)
    sim = f" · {tx('simulated')}" if _simulated(rep.session["plant"]) else ""
    parts = [f"<!doctype html><html lang={lang}><head><meta charset=utf-8><title>kneetune: {_esc(tx('title'))} "
             f"{_esc(tx('subtitle', code=rep.subject['code'], session=rep.session['id']))}{_esc(sim)}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>{_esc(tx('title'))}: {_esc(tx('subtitle', code=rep.subject['code'], session=rep.session['id']))}"
             f"</h1>",
             f"<p class=small>{_esc(tx('generated', when=tx.when(rep.generated_at), software=rep.software))}</p>",
             *_html_summary(rep, tx), f"<h2>{_esc(tx('data_pages'))}</h2>"]
    for i, (title, headers, rows) in enumerate(secs):
        parts.append(f"<h2>{_esc(title)}</h2>")
        parts.append(_table(headers, rows, "t" + str(i)))
        if i == 3:   # after the Table IV analogue
            parts.append(f"<p class=small>{_esc(_method_note(rep, tx))}</p>")
            parts.append(f"<h2>{_esc(tx('sec_fig6'))}</h2>")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if fig["curves"]:
                    parts.append(f"<figure>{to_svg(figure_prims(rep, fig, tx))}</figure>")
                else:
                    parts.append(f"<p class=warn>{_esc(tx('no_strides', condition=fig['condition']))}</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


# -- PDF ----------------------------------------------------------------------------------------
FONT = "DejaVu"


def font_files() -> dict[str, Path]:
    """DejaVu Sans (regular and bold) as shipped in matplotlib's data directory (no import of matplotlib)."""
    import importlib.util

    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("matplotlib is not installed: it ships the report's font (DejaVu Sans)")
    ttf = Path(next(iter(spec.submodule_search_locations))) / "mpl-data" / "fonts" / "ttf"
    return {"": ttf / "DejaVuSans.ttf", "B": ttf / "DejaVuSans-Bold.ttf"}


def _words(text: str) -> list[str]:
    return [w for w in text.replace("\n", " ").split(" ") if w]


def _wrap(pdf: FPDF, text: str, width: float) -> list[str]:
    """Greedy word wrap of ``text`` to ``width`` mm in the current font (a word wider than a line is cut)."""
    lines = []
    for para in (text or "").split("\n"):
        cur = ""
        for word in para.split(" "):
            cand = word if not cur else cur + " " + word
            if pdf.get_string_width(cand) <= width:
                cur = cand
                continue
            if cur:
                lines.append(cur)
            while pdf.get_string_width(word) > width and len(word) > 1:
                n = max(1, int(len(word) * width / pdf.get_string_width(word)))
                lines.append(word[:n])
                word = word[n:]
            cur = word
        lines.append(cur)
    return lines


def column_widths(pdf: FPDF, headers: list[str], rows: list[list[str]], size: float, total: float) -> list[float]:
    """Column widths (mm) filling at most ``total``: never narrower than a header's longest word
    (bold), so headers break only between words; the rest shared by how much each column wants."""
    pad = 2.0
    pdf.set_font(FONT, "B", size)
    floor = [max([pdf.get_string_width(w) for w in _words(h)] or [0.0]) + pad for h in headers]
    pdf.set_font(FONT, "", size)
    n = len(headers)
    cell_word = [max([pdf.get_string_width(w) for r in rows for w in _words(r[c])] or [0.0]) + pad for c in range(n)]
    floor = [max(f, min(cw, 0.18 * total), 6.0) for f, cw in zip(floor, cell_word, strict=True)]
    pdf.set_font(FONT, "B", size)
    want = [pdf.get_string_width(h) / 2 + pad for h in headers]   # a header may take two lines
    pdf.set_font(FONT, "", size)
    want = [min(max(w, max([pdf.get_string_width(r[c]) for r in rows] or [0.0]) + pad), 0.45 * total)
            for c, w in enumerate(want)]
    want = [max(w, f) for w, f in zip(want, floor, strict=True)]
    if sum(want) <= total:
        return want
    spare = total - sum(floor)
    extra = [w - f for w, f in zip(want, floor, strict=True)]
    return [f + (spare * e / sum(extra) if sum(extra) else 0.0) for f, e in zip(floor, extra, strict=True)]


def _pdf_table(pdf: FPDF, headers: list[str], rows: list[list[str]], size: float = 7.0) -> None:
    """A bordered table; columns sized by `column_widths` (shrinking the font if the headers' words
    do not fit), cells wrapped at spaces, the header repeated on new pages."""
    pdf.set_font(FONT, "B", size)
    while size > 5.0 and sum(max([pdf.get_string_width(w) for w in _words(h)] or [0.0]) + 2.0
                             for h in headers) > pdf.epw:
        size -= 0.5
        pdf.set_font(FONT, "B", size)
    line_h = size * 0.45
    widths = column_widths(pdf, headers, rows, size, pdf.epw)

    def row(cells: list[str], bold: bool) -> None:
        pdf.set_font(FONT, "B" if bold else "", size)
        wrapped = [_wrap(pdf, c, w - 1.6) for c, w in zip(cells, widths, strict=True)]
        h = max(len(w) for w in wrapped) * line_h + 1.2
        if pdf.get_y() + h > pdf.page_break_trigger:
            pdf.add_page()
            if not bold:
                row(headers, True)
                pdf.set_font(FONT, "", size)
        x, y = pdf.l_margin, pdf.get_y()
        for lines, w in zip(wrapped, widths, strict=True):
            if bold:
                pdf.set_fill_color(232, 232, 232)
            pdf.rect(x, y, w, h, style="DF" if bold else "D")
            for i, line in enumerate(lines):
                pdf.text(x + 0.8, y + 0.6 + line_h * (i + 0.8), line)
            x += w
        pdf.set_xy(pdf.l_margin, y + h)

    row(headers, True)
    for r in rows:
        row(r, False)


def _pdf_heading(pdf: FPDF, text: str, size: float = 10.0) -> None:
    pdf.ln(2)
    if pdf.get_y() > pdf.page_break_trigger - 25:   # no title and header alone at a page's foot
        pdf.add_page()
    pdf.set_font(FONT, "B", size)
    pdf.multi_cell(0, size * 0.5, text, align="L", new_x="LMARGIN", new_y="NEXT")


def _pdf_para(pdf: FPDF, text: str, size: float = 8.5, bold_lead: str = "") -> None:
    if bold_lead:
        pdf.set_font(FONT, "B", size)
        pdf.write(size * 0.5, bold_lead + ": ")
    pdf.set_font(FONT, "", size)
    pdf.multi_cell(0, size * 0.5, text, align="L", new_x="LMARGIN", new_y="NEXT")


def _pdf_summary(pdf: FPDF, rep: Report, tx: Texts) -> None:
    sm = _summary(rep, tx)
    if _simulated(rep.session["plant"]):
        pdf.set_draw_color(180, 0, 0)
        pdf.set_text_color(180, 0, 0)
        pdf.set_line_width(0.8)
        y = pdf.get_y() + 1
        pdf.rect(pdf.l_margin, y, pdf.epw, 10)
        pdf.set_font(FONT, "B", 16)
        pdf.set_xy(pdf.l_margin + 2, y + 2)
        pdf.cell(pdf.get_string_width(tx("simulated")) + 4, 6, tx("simulated"))
        pdf.set_font(FONT, "", 9)
        pdf.cell(0, 6, tx("simulated_note"))
        pdf.set_xy(pdf.l_margin, y + 12)
        pdf.set_draw_color(0, 0, 0)
        pdf.set_text_color(0, 0, 0)
        pdf.set_line_width(0.2)
    _pdf_heading(pdf, tx("summary"), 12)
    label_w = 30.0
    for k, v in sm["kv"]:
        pdf.set_font(FONT, "B", 9)
        y = pdf.get_y()
        pdf.cell(label_w, 5, k)
        pdf.set_font(FONT, "", 9)
        pdf.set_xy(pdf.l_margin + label_w, y)
        pdf.multi_cell(pdf.epw - label_w, 5, v, align="L", new_x="LMARGIN", new_y="NEXT")
    _pdf_heading(pdf, tx("results"))
    _pdf_table(pdf, _result_headers(tx), sm["results"], size=8.0)
    _pdf_heading(pdf, tx("settings"))
    _pdf_para(pdf, sm["settings"])
    _pdf_para(pdf, "" if sm["diffs"] else tx("as_table_i"), bold_lead=tx("vs_table_i"))
    for d in sm["diffs"]:
        _pdf_para(pdf, "• " + d)
    pdf.ln(1)
    _pdf_para(pdf, sm["marks"], bold_lead=tx("marks"))
    _pdf_para(pdf, sm["suggestions"], bold_lead=tx("suggestions"))
    _pdf_para(pdf, sm["safety"], bold_lead=tx("safety_summary"))
    for title, text in sm["notes"]:
        _pdf_para(pdf, text or tx("notes_empty"), bold_lead=title)


def render_pdf(rep: Report, progress: Progress = _no_progress, lang: str = "en") -> bytes:
    """The report as PDF (A4 landscape; DejaVu Sans, figures as vectors), in ``lang``."""
    from fpdf import FPDF

    tx = Texts(lang)
    pdf = FPDF(orientation="L", unit="mm", format="A4")
    for style, path in font_files().items():
        pdf.add_font(FONT, style, str(path))
    pdf.set_lang(lang)
    pdf.set_title(f"{tx('title')}: {tx('subtitle', code=rep.subject['code'], session=rep.session['id'])}")
    pdf.set_creation_date(datetime.datetime.fromtimestamp(rep.generated_at, datetime.UTC))
    pdf.set_auto_page_break(True, 12)
    pdf.add_page()
    pdf.set_font(FONT, "B", 15)
    pdf.cell(0, 9, f"{tx('title')}: {tx('subtitle', code=rep.subject['code'], session=rep.session['id'])}",
             new_x="LMARGIN", new_y="NEXT")
    pdf.set_font(FONT, "", 8)
    pdf.cell(0, 5, tx("generated", when=tx.when(rep.generated_at), software=rep.software), new_x="LMARGIN",
             new_y="NEXT")
    _pdf_summary(pdf, rep, tx)
    pdf.add_page()
    pdf.set_font(FONT, "B", 13)
    pdf.cell(0, 7, tx("data_pages"), new_x="LMARGIN", new_y="NEXT")
    for i, (title, headers, rows) in enumerate(_sections(rep, tx)):
        _pdf_heading(pdf, title)
        _pdf_table(pdf, headers, rows)
        if i == 3:   # after the Table IV analogue
            pdf.set_font(FONT, "", 7)
            pdf.multi_cell(0, 4, _method_note(rep, tx), align="L", new_x="LMARGIN", new_y="NEXT")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if not fig["curves"]:
                    continue
                # the page's width, or as wide as a whole page's height allows
                width_mm = min(pdf.epw, (pdf.page_break_trigger - pdf.t_margin - 2) / FIG_ASPECT)
                if pdf.get_y() + width_mm * FIG_ASPECT > pdf.page_break_trigger:
                    pdf.add_page()
                y = pdf.get_y()
                used = draw_pdf(pdf, figure_prims(rep, fig, tx), pdf.l_margin, y, width_mm, FONT)
                pdf.set_xy(pdf.l_margin, y + used + 2)
    return bytes(pdf.output())
