"""The session report: what was done, in what order, with what result; as HTML and PDF.

`build_report` gathers everything from the store and the recordings (subject code and
anthropometrics, session, protocol and order, Table IV and Table V analogues, one Fig. 6
analogue per condition, each trial's gain snapshot, the audit log and the safety events);
`render_html` writes one self-contained file (inline CSS and SVG, no external reference) and
`render_pdf` a PDF (fpdf2; the figures of `sessions.figures`, drawn as vectors). ``progress(fraction, what)`` is called
as the build goes, for the dashboard's progress bar.
"""

from __future__ import annotations

import datetime
import html
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from .analysis import AnalysisOptions, TrialAnalysis, analyse_trial, curve_stats, delta_pct, normative_band
from .figures import HEIGHT as _FIG_H
from .figures import WIDTH as _FIG_W
from .figures import draw_pdf, fig6_primitives, to_svg
from .instruments import fill, load_instruments
from .models import Trial
from .protocol import MODE_LABELS, plan_from_json
from .recording import Recording, RecordingError, read_recording
from .records import Records

Progress = Callable[[float, str], None]
FIG_ASPECT = _FIG_H / _FIG_W
GAIN_FIELDS = ("K", "B", "k_i", "b_i", "k_MS", "b_MS", "k_GTO", "theta_set_deg", "exit_theta_deg")


def _no_progress(_f: float, _what: str) -> None:
    """Ignore progress."""


@dataclass
class TrialResult:
    """One trial with its recording's state and its analysis."""

    trial: Trial
    recording: Recording | None
    recording_error: str
    analysis: TrialAnalysis | None
    safety_ticks: int
    falls: int | None = None      # falls of the simulated patient in the trial; None: no patient


@dataclass
class Report:
    """Everything a rendered report shows (see `build_report`)."""

    generated_at: float
    software: str
    subject: dict
    session: dict
    plan: object
    options: AnalysisOptions
    normative: object
    trials: list[TrialResult]
    table_iv: list[dict]
    table_v: list[dict]
    figures: list[dict]
    audit: list
    safety: list
    instrument_titles: dict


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
        ``progress(fraction 0..1, what)``.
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
        rec, err, an, safety_ticks, falls = None, "", None, 0, None
        try:
            rec = read_recording(Path(data_dir) / t.recording)
            an = analyse_trial(rec.records, opt, band)
            safety_ticks = int(np.count_nonzero(rec.records["safety_events"]))
            falls = patient_falls(rec.records)
        except FileNotFoundError:
            err = "no recording (was the recorder running?)"
        except RecordingError as exc:
            err = str(exc)
        results.append(TrialResult(t, rec, err, an, safety_ticks, falls))
    progress(0.8, "tables")
    # The latest done trial of each walk step counts.
    by_step: dict[int, TrialResult] = {}
    for r in results:
        if r.trial.status == "done":
            by_step[r.trial.step_index] = r
    table_iv, figures = [], []
    for c in plan.protocol.conditions:
        pair = {}
        for s in plan.steps:
            if s.kind == "walk" and s.condition == c.label and s.index in by_step:
                pair[s.slot] = by_step[s.index]
        sums = {k: (v.analysis.summary() if v.analysis else None) for k, v in pair.items()}
        m1 = sums.get(1) or {}
        m2 = sums.get(2) or {}
        table_iv.append({"condition": c.label, "mode_1": c.modes[0], "mode_2": c.modes[1],
                         "rmse_1": m1.get("rmse_mean_deg"), "sd_1": m1.get("rmse_sd_deg"), "n_1": m1.get("n_strides"),
                         "rmse_2": m2.get("rmse_mean_deg"), "sd_2": m2.get("rmse_sd_deg"), "n_2": m2.get("n_strides"),
                         "delta_pct": delta_pct(m1.get("rmse_mean_deg"), m2.get("rmse_mean_deg")),
                         "trial_1": pair[1].trial.id if 1 in pair else None,
                         "trial_2": pair[2].trial.id if 2 in pair else None})
        curves = {}
        for slot, r in pair.items():
            if r.analysis is not None and r.analysis.n_strides:
                mean, sd = curve_stats(r.analysis.knee_cycles_deg)
                rmean, _ = curve_stats(r.analysis.reference_cycles_deg)
                curves[slot] = {"mode": c.modes[slot - 1], "mean": mean, "sd": sd, "ref": rmean,
                                "toe_off_pct": float(r.analysis.stance_pct.mean())}
        figures.append({"condition": c.label, "curves": curves})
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
    progress(1.0, "done")
    return Report(time.time(), _version(), subj.model_dump(), sess.model_dump(exclude={"plan"}), plan, opt, band,
                  results, table_iv, table_v, figures, audit, safety,
                  {f"{k[0]} v{k[1]}": v.title for k, v in instruments.items()})


def _table_v_row(resp, inst) -> dict:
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
        d = a.get("D")
        row["D"] = {"first": MODE_LABELS.get(resp.presented[0]), "second": MODE_LABELS.get(resp.presented[1]),
                    "none": "no preference"}.get(d, "n/a")
    return row


def _na(v) -> str:
    return "n/a" if v is None else str(v)


def _fmt(v, digits=2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _rmse_cell(row, k) -> str:
    if row[f"rmse_{k}"] is None:
        return "-"
    return f"{row[f'rmse_{k}']:.2f} ({_fmt(row[f'sd_{k}'])}), n={row[f'n_{k}']}"


# -- figures ------------------------------------------------------------------------------------
def figure_prims(rep: Report, fig: dict) -> list:
    """Fig. 6 analogue of one condition (`sessions.figures`): knee angle mean ± SD per mode over the
    gait cycle, the normative ±1 SD band (grey), the mean recorded reference (dashed), toe off."""
    return fig6_primitives(fig["condition"], fig["curves"], rep.normative, MODE_LABELS)


# -- HTML ---------------------------------------------------------------------------------------
_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:2em auto;max-width:60em;color:#111}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #999;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left}
th{background:#eee}.num{text-align:right;font-variant-numeric:tabular-nums}.warn{color:#a00}
.small{font-size:.85em;color:#444}svg{max-width:100%;height:auto}
"""


def _esc(v) -> str:
    return html.escape("" if v is None else str(v))


def _table(headers: list[str], rows: list[list], cls: str = "") -> str:
    h = "".join(f"<th>{_esc(x)}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _when(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def _sections(rep: Report) -> list[tuple[str, list[str], list[list]]]:
    """The report's tables as (title, headers, rows): shared by HTML and PDF."""
    s, p = rep.subject, rep.plan
    out = []
    out.append(("Subject", ["code", "height (m)", "mass (kg)", "prosthetic side", "amputation level"],
                [[s["code"], f"{s['height_m']:.2f}", f"{s['mass_kg']:.1f}", s["prosthetic_side"],
                  s["amputation_level"]]]))
    ss = rep.session
    out.append(("Session", ["session", "started", "closed", "therapist", "plant", "protocol", "order"],
                [[ss["id"], _when(ss["started_at"]), _when(ss["closed_at"]), ss["therapist"], ss["plant"],
                  f"{p.protocol.id} v{p.protocol.version}",
                  (f"randomised (seed {p.seed})" if p.randomised else "as listed")
                  + ("; blinded" if p.blinded else "; not blinded")]]))
    rows = []
    trial_of = {}
    for r in rep.trials:
        trial_of.setdefault(r.trial.step_index, []).append(r.trial.id)
    for st in p.steps:
        what = (f"walk {MODE_LABELS[st.mode]} (mode {st.slot})" if st.kind == "walk" and st.slot
                else f"walk {MODE_LABELS[st.mode]} (familiarisation)" if st.kind == "walk"
                else "questionnaire")
        rows.append([st.index + 1, st.condition, what, f"{st.min_duration_s:g}" if st.kind == "walk" else "",
                     ", ".join(map(str, trial_of.get(st.index, [])))])
    out.append(("Protocol and order as run: " + p.protocol.title,
                ["step", "condition", "what", "min. s", "trials"], rows))
    out.append((f"Table IV analogue: stance-phase RMSE between θ_K and θ_phys, mean (SD) over strides, deg "
                f"(reference: {rep.options.reference}; {rep.options.rate_hz:g} Hz)",
                ["condition", "control mode 1", "RMSE 1", "control mode 2", "RMSE 2", "Δ %"],
                [[r["condition"], MODE_LABELS[r["mode_1"]], _rmse_cell(r, 1), MODE_LABELS[r["mode_2"]],
                  _rmse_cell(r, 2), "-" if r["delta_pct"] is None else f"{r['delta_pct']:+.2f}"]
                 for r in rep.table_iv]))
    v_rows = []
    for r in rep.table_v:
        if "A" in r:
            v_rows.append([f"{MODE_LABELS[r['mode_1']]} vs {MODE_LABELS[r['mode_2']]}", r["A"], r["B"], r["C"], r["D"],
                           " then ".join(MODE_LABELS[m] for m in r["presented"]), r["instrument"]])
        else:
            v_rows.append([f"{MODE_LABELS[r['mode_1']]} vs {MODE_LABELS[r['mode_2']]}",
                           "; ".join(f"{k}: {v}" for k, v in r["labels"].items()), "", "", "",
                           " then ".join(MODE_LABELS[m] for m in r["presented"]), r["instrument"]])
    out.append(("Table V analogue: questionnaire (A: stance-to-swing, 1 too easy - 5 too difficult; B: constrained "
                "by HuMRAC, 1 not at all - 5 absolutely; C: natural perception of mode 2 vs mode 1, 1 much worse - "
                "5 much better; D: preferred mode). * C was asked in the walked order (mode 1 after mode 2) and is "
                "mirrored (6 - C).", ["pair", "A", "B", "C", "D", "walked", "instrument"], v_rows))
    t_rows = []
    for r in rep.trials:
        t = r.trial
        dur = "-" if t.ended_at is None else f"{t.ended_at - t.started_at:.1f}"
        rec = r.recording
        state = r.recording_error or ("complete" if rec.complete else "cut (no end marker)")
        if rec is not None and rec.torn_tail_bytes:
            state += f"; torn tail {rec.torn_tail_bytes} B ignored ({rec.torn_reason})"
        if rec is not None and rec.lost_total:
            state += f"; {rec.lost_total} samples lost by the recorder"
        sm = r.analysis.summary() if r.analysis else {}
        t_rows.append([t.id, t.condition, t.slot or "F", MODE_LABELS[t.control_mode], _when(t.started_at), dur,
                       t.status, len(rec.records) if rec is not None else 0, sm.get("n_strides", "-"),
                       _fmt(sm.get("rmse_mean_deg")), r.safety_ticks, "-" if r.falls is None else r.falls, state])
    out.append(("Trials (falls: of the simulated patient; - on hardware)",
                ["trial", "cond.", "mode", "control mode", "started", "s", "status", "samples", "strides",
                 "RMSE", "safety ticks", "falls", "recording"], t_rows))
    g_rows = []
    for r in rep.trials:
        sch = r.trial.schedule
        for k in (1, 2, 3, 4):
            g = sch[f"state{k}"]
            g_rows.append([r.trial.id, f"v{sch['version']} {sch['impedance']}", k]
                          + [_fmt(g.get(f), 3) if isinstance(g.get(f), int | float) else "-" for f in GAIN_FIELDS])
    out.append(("Gain schedule of each trial (Table I units: Nm/deg, Nms/deg, deg); HuMRAC as in the trial's mode",
                ["trial", "schedule", "state", *GAIN_FIELDS], g_rows))
    out.append(("Safety events", ["at", "trial", "kind", "detail"],
                [[_when(e.at), e.trial_id or "-", e.kind, e.detail] for e in rep.safety]
                or [["-", "-", "none recorded", ""]]))
    out.append(("Audit log (append-only)", ["#", "at", "user", "action", "old", "new", "applied", "reason", "detail"],
                [[e.id, _when(e.at), e.user_name, e.action, _short(e.old), _short(e.new), "yes" if e.applied else "no",
                  e.reason, e.detail] for e in rep.audit]))
    return out


def _short(v, n=160) -> str:
    import json

    s = "" if v is None else json.dumps(v, sort_keys=True)
    return s if len(s) <= n else s[:n - 3] + "..."


def _method_note(rep: Report) -> str:
    nb = rep.normative
    return (f"Strides from the recorded prosthetic-side heel strikes; stance from heel strike to toe off. "
            f"RMSE per stride = sqrt(mean((θ_phys − θ_K)²)) over stance (eq. 19, typo fixed), "
            f"at {rep.options.rate_hz:g} Hz; "
            f"reference: {rep.options.reference} ({'the reference channel the controller ran with' if rep.options.reference == 'recorded' else 'the normative mean laid onto each stride'}). "  # noqa: E501
            f"Δ % = 100 (RMSE₂ − RMSE₁)/RMSE₁. Normative band: Schwartz et al. 2008 knee flexion, {nb.band} band "
            f"(v* = {nb.v_star:.3f} at {rep.plan.protocol.speed_m_s:g} m/s; typically developing children: a shape "
            f"reference).")


def render_html(rep: Report, progress: Progress = _no_progress) -> str:
    """The report as one self-contained HTML document (inline CSS and SVG)."""
    secs = _sections(rep)
    parts = [f"<!doctype html><html lang=en><head><meta charset=utf-8><title>kneetune report: session "
             f"{rep.session['id']} ({_esc(rep.subject['code'])})</title><style>{_CSS}</style></head><body>",
             f"<h1>kneetune session report: subject {_esc(rep.subject['code'])}, session {rep.session['id']}</h1>",
             f"<p class=small>Generated {_when(rep.generated_at)} by {_esc(rep.software)}.</p>"]
    for i, (title, headers, rows) in enumerate(secs):
        parts.append(f"<h2>{_esc(title)}</h2>")
        parts.append(_table(headers, rows, "t" + str(i)))
        if title.startswith("Table IV"):
            parts.append(f"<p class=small>{_esc(_method_note(rep))}</p>")
            parts.append("<h2>Fig. 6 analogue: knee angle over the gait cycle</h2>")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if fig["curves"]:
                    parts.append(f"<figure>{to_svg(figure_prims(rep, fig))}</figure>")
                else:
                    parts.append(f"<p class=warn>Condition {_esc(fig['condition'])}: no analysed strides yet.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _latin1(s) -> str:
    s = "" if s is None else str(s)
    for a, b in (("θ", "theta"), ("Δ", "Delta"), ("−", "-"), ("₁", "1"), ("₂", "2"), ("²", "^2"), ("–", "-"),
                 ("—", "-"), ("…", "...")):
        s = s.replace(a, b)
    return s.encode("latin-1", "replace").decode("latin-1")


def _wrap(pdf, text: str, width: float) -> list[str]:
    """Greedy word wrap of ``text`` to ``width`` mm in the current font (long words are cut)."""
    lines, cur = [], ""
    for word in text.split(" "):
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


def _pdf_table(pdf, headers: list[str], rows: list[list[str]], size: float = 7.0) -> None:
    """A bordered table; columns sized to their content, cells wrapped, header repeated on new pages."""
    line_h = size * 0.45
    pdf.set_font("Helvetica", "", size)
    n = len(headers)
    natural = [max(pdf.get_string_width(r[c]) for r in [headers, *rows]) + 2.0 for c in range(n)]
    natural = [min(max(w, 8.0), 0.45 * pdf.epw) for w in natural]
    widths = [w * pdf.epw / sum(natural) for w in natural] if sum(natural) > pdf.epw else natural

    def row(cells, bold):
        pdf.set_font("Helvetica", "B" if bold else "", size)
        wrapped = [_wrap(pdf, c, w - 1.6) for c, w in zip(cells, widths, strict=True)]
        h = max(len(w) for w in wrapped) * line_h + 1.2
        if pdf.get_y() + h > pdf.page_break_trigger:
            pdf.add_page()
            if not bold:
                row(headers, True)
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


def render_pdf(rep: Report, progress: Progress = _no_progress) -> bytes:
    """The report as PDF (A4 landscape; core fonts, figures as PNG)."""
    from fpdf import FPDF

    pdf = FPDF(orientation="L", unit="mm", format="A4")
    pdf.set_creation_date(datetime.datetime.fromtimestamp(rep.generated_at, datetime.UTC))
    pdf.set_auto_page_break(True, 12)
    pdf.add_page()
    pdf.set_font("Helvetica", "B", 15)
    pdf.cell(0, 9, _latin1(f"kneetune session report: subject {rep.subject['code']}, session {rep.session['id']}"),
             new_x="LMARGIN", new_y="NEXT")
    pdf.set_font("Helvetica", "", 8)
    pdf.cell(0, 5, _latin1(f"Generated {_when(rep.generated_at)} by {rep.software}."), new_x="LMARGIN", new_y="NEXT")
    for title, headers, rows in _sections(rep):
        pdf.ln(2)
        if pdf.get_y() > pdf.page_break_trigger - 25:   # no title and header alone at a page's foot
            pdf.add_page()
        pdf.set_font("Helvetica", "B", 10)
        pdf.multi_cell(0, 5, _latin1(title), new_x="LMARGIN", new_y="NEXT")
        _pdf_table(pdf, [_latin1(h) for h in headers], [[_latin1(c) for c in r] for r in rows])
        if title.startswith("Table IV"):
            pdf.set_font("Helvetica", "", 7)
            pdf.multi_cell(0, 4, _latin1(_method_note(rep)), new_x="LMARGIN", new_y="NEXT")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if not fig["curves"]:
                    continue
                width_mm = 150.0
                if pdf.get_y() + width_mm * FIG_ASPECT > pdf.page_break_trigger:
                    pdf.add_page()
                y = pdf.get_y()
                used = draw_pdf(pdf, figure_prims(rep, fig), pdf.l_margin, y, width_mm, _latin1)
                pdf.set_xy(pdf.l_margin, y + used + 2)
    return bytes(pdf.output())
