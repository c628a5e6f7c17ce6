"""The words and tables of the session report, shared by its HTML and PDF.

The first page is a clinical summary for a doctor (who, when, what was tested, the result per
condition in words and numbers, the settings the session ended with against Table I, marked
trials, suggested gains used, safety, notes, and a SIMULATED mark when the knee was the
simulator); `sections` are the data pages that follow.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .analysis import (
    HUMRAC_KINDS,
)
from .figures import fig6_primitives
from .protocol import MODE_LABELS
from .report import Report, TrialResult
from .report_events import (
    ESTOP_KINDS,
    GAIN_FIELDS,
    action_label,
    describe_change,
    flags_of_detail,
    safety_kind,
    schedule_diff,
    table_i,
    trial_of,
)
from .report_suggestions import suggestion_headers, suggestion_rows, suggestions_summary
from .report_text import Texts

if TYPE_CHECKING:

    from .figures import Prim
    from .protocol import Plan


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


def summary(rep: Report, tx: Texts) -> dict[str, Any]:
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


def result_headers(tx: Texts) -> list[str]:
    return [tx("res_condition"), tx("h_mode_1"), tx("res_rmse"), tx("h_mode_2"), tx("res_rmse"), tx("res_change"),
            tx("res_preferred"), tx("res_words")]


def simulated(plant: str) -> bool:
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


def sections(rep: Report, tx: Texts) -> list[tuple[str, list[str], list[list[str]]]]:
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


def method_note(rep: Report, tx: Texts) -> str:
    nb = rep.normative
    return tx("method", rate=tx.num(rep.options.rate_hz, 0), reference_words=tx(f"ref_words_{rep.options.reference}"),
              band=nb.band, v_star=tx.num(nb.v_star, 3), speed=tx.num(rep.plan.protocol.speed_m_s))


def figure_prims(rep: Report, fig: dict[str, Any], tx: Texts | None = None) -> list[Prim]:
    """Fig. 6 analogue of one condition (`sessions.figures`): knee angle mean ± SD per mode over the
    gait cycle, the normative ±1 SD band (grey), the mean recorded reference (dashed), toe off."""
    tx = tx or Texts()
    labels = {k: tx(f"fig_{k}") for k in ("condition", "band", "mode", "reference", "x", "y")}
    return fig6_primitives(fig["condition"], fig["curves"], rep.normative, MODE_LABELS, labels)
