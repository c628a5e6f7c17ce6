"""The session report on a simulated session: Table IV/V analogues in self-contained HTML, a PDF that renders."""

from __future__ import annotations

import html as html_module
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from sessions.analysis import AnalysisOptions
from sessions.clinic import Clinic
from sessions.report import build_report
from sessions.report_html import render_html
from sessions.report_pdf import render_pdf
from sessions.simulate import simulated_session
from sessions.store import open_store

ARTIFACTS = Path(os.environ.get("KNEETUNE_TEST_ARTIFACTS", Path(__file__).parents[1] / "artifacts"))


class Tables(HTMLParser):
    """Collects each <table> as rows of cell texts, and every src/href attribute."""

    def __init__(self):
        super().__init__()
        self.tables, self.links, self._cell = [], [], None

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("src", "href") and v]
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append(self._cell)
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _add_audit_at(clinic, at, user, action, old, new, reason=""):
    """An audit entry at a chosen time (the simulated session's trials lie on a made-up timeline)."""
    import json

    with clinic._lock:
        clinic._db.execute("INSERT INTO audit (at, user_name, action, old, new, reason, applied, detail) "
                           "VALUES (?, ?, ?, ?, ?, ?, 1, '')",
                           (at, user, action, json.dumps(old), json.dumps(new), reason))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    clinic = Clinic(open_store(d))
    sid = simulated_session(clinic, d, seconds=30.0, randomise=True, seed=3)
    clinic.add_safety_event(sid, None, "estop", "pressed by the therapist")
    trials = clinic.trials(sid)
    clinic.add_safety_event(sid, trials[2].id, "estop during trial", "e-stop latched in 412 ticks")
    clinic.add_safety_event(sid, trials[1].id, "safety flags", "safety flags 0x107 raised in 7652 ticks")
    old = trials[3].schedule
    new = {**old, "version": old["version"] + 1, "state3": {**old["state3"], "k_i": 0.5, "exit_theta_deg": 45.0}}
    _add_audit_at(clinic, trials[3].started_at + 5.0, "anna", "gains", old, new, "swing too slow")
    after = {**old, "version": old["version"] + 2, "state1": {**old["state1"], "K": 4.0}}
    _add_audit_at(clinic, trials[-1].ended_at + 10.0, "anna", "gains", old, after, "stiffer stance")
    with clinic._lock:
        clinic._db.execute("UPDATE sessions SET notes = ? WHERE id = ?", ("Treadmill at 2.7 km/h; "
                                                                          "new socket.", sid))
    progress = []
    # Against the normative band, not the recorded reference: in the HuMRAC trials the recorded
    # reference is the CLME estimate, which the virtual patient's swing (the thigh flexed far
    # beyond the training data) leaves invalid for most of each stride (docs/simulator.md)
    rep = build_report(clinic, sid, d, AnalysisOptions(reference="normative"),
                       progress=lambda f, what: progress.append(f))
    return rep, progress, d


@pytest.fixture(scope="module")
def recorded(report):
    """The same session analysed against the recorded reference (the report's default)."""
    rep, _, d = report
    return build_report(Clinic(open_store(d)), rep.session["id"], d)


def test_humrac_conditions_fall_back_to_the_normative_band_and_say_so(report, recorded, tmp_path):
    """With the CLME reference invalid for most of each stride, the recorded reference leaves the HuMRAC
    walks without strides: the condition is measured against the normative band instead (both walks, so the
    Delta compares like with like), marked in the tables and explained in words."""
    rep, _, _ = report
    rows = {r["condition"]: r for r in recorded.table_iv}
    by_id = {r.trial.id: r for r in recorded.trials}
    fell_back = [r for r in rows.values() if r["fallback"]]
    assert fell_back, "the virtual patient's HuMRAC walks lose their recorded reference"
    for r in rows.values():
        humrac_walk = any(by_id[r[f"trial_{k}"]].trial.humrac for k in (1, 2))
        assert r["fallback"] == humrac_walk or not r["fallback"]
        if r["fallback"]:
            assert r["n_1"] >= 2 and r["n_2"] >= 2 and r["delta_pct"] is not None   # no "not complete"
            # the same numbers as the whole report against the normative band
            want = next(x for x in rep.table_iv if x["condition"] == r["condition"])
            assert r["rmse_1"] == pytest.approx(want["rmse_1"]) and r["rmse_2"] == pytest.approx(want["rmse_2"])
            assert {by_id[r["trial_1"]].reference, by_id[r["trial_2"]].reference} == {"normative"}
            assert r["invalid_pct"] > 10
        else:
            assert {by_id[r["trial_1"]].reference, by_id[r["trial_2"]].reference} == {"recorded"}
    flat = " ".join(_pdf_text(render_pdf(recorded), tmp_path, "-l", "1").split())
    assert "Not complete" not in flat
    assert "HuMRAC's recorded reference was invalid for up to" in flat and "normative band" in flat
    assert f"{fell_back[0]['condition']} (normative)" in flat
    de = " ".join(_pdf_text(render_pdf(recorded, lang="de"), tmp_path, "-l", "1").split())
    assert "Referenz von HuMRAC war in bis zu" in de


def test_each_trial_says_what_humrac_did(recorded):
    """Per trial, the shares of its time HuMRAC was active, fading out and faded (reference invalid); off: '-'."""
    html = render_html(recorded)
    tables = Tables()
    tables.feed(html)
    trials = next(t for t in tables.tables if t and "HuMRAC (share of the trial)" in t[0])
    col = trials[0].index("HuMRAC (share of the trial)")
    cells = {int(row[0]): row[col] for row in trials[1:]}
    for r in recorded.trials:
        if not r.trial.humrac:
            assert r.humrac is None and cells[r.trial.id] == "-"
            continue
        shares = dict(re.findall(r"(active|fading out|faded: reference invalid|off) (\d+) %", cells[r.trial.id]))
        assert abs(sum(map(int, shares.values())) - 100) <= 2, cells[r.trial.id]
        invalid = ~np.isfinite(r.recording.records["reference_knee_angle_deg"])
        want = 100 * np.count_nonzero(invalid) / len(invalid)
        got = int(shares.get("fading out", 0)) + int(shares.get("faded: reference invalid", 0))
        assert abs(got - want) <= 2, (cells[r.trial.id], want)


def test_an_estop_reset_mid_trial_is_reported_as_what_happened(recorded, tmp_path):
    """A latch pressed and reset during a trial reads "reset ... the trial went on", never "latched at the end
    of the trial"; a latch still set when the trial stopped reads so."""
    import dataclasses

    from controller.runtime.ipc import Flag
    from sessions.models import SafetyEvent
    from sessions.report_events import recorded_safety

    first, second = recorded.trials[0], recorded.trials[1]
    trials = []
    for r, window in ((first, slice(5000, 8000)), (second, slice(9000, None))):
        recs = r.recording.records.copy()
        recs["flags"][window] |= int(Flag.ESTOP)
        trials.append(dataclasses.replace(r, recording=dataclasses.replace(r.recording, records=recs),
                                          safety=recorded_safety(recs)))
    latch = [next(f for f in t.safety if f["flag"] == "ESTOP") for t in trials]
    assert latch[0]["at_end"] is False and latch[1]["at_end"] is True
    pressed = SafetyEvent(id=900, session_id=recorded.session["id"], trial_id=first.trial.id,
                          at=first.trial.started_at + 5, kind="estop latched",   # as stored before the kind "estop"
                          detail="the e-stop was latched by anna (therapist) during the trial")
    held = SafetyEvent(id=901, session_id=recorded.session["id"], trial_id=second.trial.id,
                       at=second.trial.ended_at, kind="estop latched",
                       detail="the e-stop was latched when the trial stopped")
    rep = dataclasses.replace(recorded, trials=trials + recorded.trials[2:], safety=[*recorded.safety, pressed, held])
    html = html_module.unescape(render_html(rep))
    assert "latched 5.0 s into the trial and reset 3.0 s later; the trial went on" in html
    assert "latched 9.0 s into the trial and still latched when it ended" in html
    assert "e-stop latched at the end of the trial" not in html   # each latch is told once, from the recording
    de = html_module.unescape(render_html(rep, lang="de"))
    assert "5,0 s nach Versuchsbeginn ausgelöst und 3,0 s später zurückgesetzt" in de


def _pdf_text(pdf: bytes, tmp_path, *args) -> str:
    if shutil.which("pdftotext") is None:   # as the browser tests: skipped with the reason, except where CI runs
        why = "pdftotext (Debian's poppler-utils: apt-get install poppler-utils) is needed to read the PDF"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    (tmp_path / "r.pdf").write_bytes(pdf)
    return subprocess.run(["pdftotext", *args, str(tmp_path / "r.pdf"), "-"], capture_output=True, text=True,
                          check=True).stdout


def test_progress_is_reported_from_start_to_end(report):
    _rep, progress, _ = report
    assert progress[0] < 0.1 and progress[-1] == 1.0 and progress == sorted(progress) and len(progress) >= 6


def test_table_iv_analogue_compares_each_condition_on_its_strides(report):
    """Each condition's pair of walks has strides, an RMSE with its SD, and the Delta of eq. 19's
    means. (Which way HuMRAC moves the RMSE is the virtual patient's measurement, reported with
    the simulator's validation, not pinned by the report.)"""
    rep, _, _ = report
    rows = {r["condition"]: r for r in rep.table_iv}
    assert set(rows) == {"1", "2", "3"}
    for r in rows.values():
        assert r["n_1"] >= 2 and r["n_2"] >= 2 and r["sd_1"] is not None   # strides with a fall left out
        assert r["delta_pct"] == pytest.approx(100.0 * (r["rmse_2"] - r["rmse_1"]) / r["rmse_1"])


def test_falls_of_the_simulated_patient_are_counted_per_trial(report):
    rep, _, _ = report
    for r in rep.trials:
        fallen = r.recording.records["fallen"].astype(bool)
        assert r.falls == int(np.count_nonzero(fallen[1:] & ~fallen[:-1]))   # each fall: a pause on the ground


def test_each_fall_is_a_timed_safety_event(report):
    """A fall of the simulated patient is listed in the safety events on its own row, at its time, and
    counted on the first page."""
    import dataclasses

    from sessions.report_events import fall_starts_s, recorded_safety

    rep, _, _ = report
    r0 = rep.trials[0]
    recs = r0.recording.records.copy()
    recs["fallen"] = 0
    recs["fallen"][4000:5500] = 1
    recs["fallen"][12000:13000] = 1
    starts = fall_starts_s(recs)
    assert starts == pytest.approx([4.0, 12.0], abs=0.01)
    fell = dataclasses.replace(r0, recording=dataclasses.replace(r0.recording, records=recs),
                               safety=recorded_safety(recs))
    others = []
    for r in rep.trials[1:]:   # the virtual patient of the other trials may fall too: not here
        upright = r.recording.records.copy()
        upright["fallen"] = 0
        others.append(dataclasses.replace(r, recording=dataclasses.replace(r.recording, records=upright),
                                          safety=recorded_safety(upright)))
    rep = dataclasses.replace(rep, trials=[fell, *others])
    tables = Tables()
    tables.feed(html_module.unescape(render_html(rep)))
    safety = next(t for t in tables.tables if t and t[0][:3] == ["when", "trial", "event"])
    rows = [row for row in safety[1:] if row[2] == "simulated patient fell"]
    assert [(row[1], row[4]) for row in rows] == [(str(r0.trial.id), f"{t:.1f} s into the trial") for t in starts]
    assert f"simulated patient fell ×2 (trial {r0.trial.id})" in " ".join(_summary_text(rep))


def _summary_text(rep):
    from sessions.report_content import summary
    from sessions.report_text import Texts

    return [str(v) for v in summary(rep, Texts("en")).values()]


def test_fall_times_need_a_patient():
    from sessions.recording import FILE_DTYPE
    from sessions.report_events import fall_starts_s

    r = np.zeros(6, FILE_DTYPE)
    r["t_ns"] = np.arange(6) * 1_000_000
    r["fallen"] = [1, 0, 0, 1, 1, 0]
    assert fall_starts_s(r) == pytest.approx([0.0, 0.003])
    r["contacts"] = -1
    assert fall_starts_s(r) == []


def test_falls_need_a_patient_in_the_recording():
    from sessions.recording import FILE_DTYPE
    from sessions.report import patient_falls

    r = np.zeros(5, FILE_DTYPE)
    r["falls"] = [3, 3, 4, 4, 5]                  # cumulative since the controller started
    r["contacts"] = [1, 0, 0, 4, 5]
    assert patient_falls(r) == 2
    r["contacts"] = -1                            # the hardware senses no body
    assert patient_falls(r) is None
    old = np.zeros(5, [(n, FILE_DTYPE[n]) for n in FILE_DTYPE.names if n != "falls"])
    assert patient_falls(old) is None             # a recording from before the field


def test_html_is_self_contained_and_holds_the_tables(report):
    rep, _, _ = report
    html = render_html(rep)
    p = Tables()
    p.feed(html)
    assert p.links == []                                   # nothing fetched from anywhere
    assert "<script" not in html and "<link" not in html
    assert html.count("<svg") == 3                         # one Fig. 6 analogue per condition
    table_iv = next(t for t in p.tables if t[0][:2] == ["condition", "control mode 1"] and t[0][5] == "Δ %")
    assert [row[0] for row in table_iv[1:]] == ["1", "2", "3"]
    delta = {row[0]: float(row[5].replace("\u2212", "-")) for row in table_iv[1:]}
    assert delta == pytest.approx({r["condition"]: r["delta_pct"] for r in rep.table_iv}, abs=0.06)
    trials = next(t for t in p.tables if "falls (simulated patient)" in t[0])
    falls_col = trials[0].index("falls (simulated patient)")
    assert [row[falls_col] for row in trials[1:]] == [str(r.falls) for r in rep.trials]
    assert re.fullmatch(r"\d+\.\d\d \(\d+\.\d\d\), n\u00a0=\u00a0\d+", table_iv[1][2])
    table_v = next(t for t in p.tables if t[0][:5] == ["pair", "A", "B", "C", "D"])
    assert len(table_v) == 4 and table_v[1][1] in ("3 vs 2", "2 vs 3")
    texts = [" ".join(c for row in t for c in row) for t in p.tables]
    assert any("e-stop" in t and "pressed by the therapist" in t for t in texts)     # safety events
    assert any("trial started" in t and "session opened" in t for t in texts)         # audit log, in words
    assert any("spindle stiffness (Nm/°)" in t and "exit rate (°/s)" in t for t in texts)  # every gain column
    assert "randomised (seed 3)" in html


def test_safety_events_and_audit_are_in_words_not_hex_or_json(report):
    rep, _, _ = report
    p = Tables()
    p.feed(render_html(rep))
    safety = next(t for t in p.tables if t[0][:3] == ["when", "trial", "event"])
    events = {row[2] for row in safety[1:]}
    assert {"e-stop", "e-stop during the trial", "knee at a range wall"} <= events
    trial_2 = rep.trials[1].trial.id
    # the stored hex mask of trial 2 is replaced by the recording's flags, one row each
    assert not any("0x" in c or "ticks" in c for row in safety for c in row)
    assert sum(1 for row in safety[1:] if row[1] == str(trial_2)) >= 2
    audit = next(t for t in p.tables if t[0][:4] == ["#", "when", "who", "what"])
    cells = [c for row in audit[1:] for c in row]
    assert not any("{" in c or '"' in c or "trial.start" in c for c in cells)
    change = next(row for row in audit[1:] if row[3] == "gains changed")
    assert change[2] == "anna" and change[7] == "swing too slow" and change[4] == str(rep.trials[3].trial.id)
    assert "state 3 (swing flexion): intrinsic stiffness (Nm/°) 1.4 → 0.5" in change[5]
    assert "exit angle (°) 50 → 45" in change[5]


def test_trials_with_an_estop_or_a_gain_change_are_marked(report):
    rep, _, _ = report
    marks = {r.trial.id: r.marks for r in rep.trials}
    ids = [r.trial.id for r in rep.trials]
    assert marks[ids[2]]["estop"] and not marks[ids[0]]["estop"]
    assert marks[ids[3]]["gain_changes"] == 1 and sum(m["gain_changes"] for m in marks.values()) == 1
    p = Tables()
    p.feed(render_html(rep))
    table = next(t for t in p.tables if t[0][:2] == ["trial", "condition"] and "marks" in t[0])
    col = table[0].index("marks")
    by_id = {row[0]: row[col] for row in table[1:]}
    assert by_id[str(ids[2])] == "E-STOP" and by_id[str(ids[3])] == "gains changed ×1" and by_id[str(ids[0])] == ""


def test_first_page_is_a_clinical_summary(report, tmp_path):
    rep, _, _ = report
    page1 = _pdf_text(render_pdf(rep), tmp_path, "-l", "1")
    flat = " ".join(page1.split())
    c2 = next(r for r in rep.table_iv if r["condition"] == "2")   # in words, whichever way it went
    closer = "NeurImp + HuMRAC" if c2["delta_pct"] < 0 else "NeurImp"
    for phrase in ("SIMULATED", "virtual patient on MuJoCo, body S1 (1.78 m, 85 kg)", "Clinical summary",
                   rep.subject["code"], f"{rep.subject['height_m']:.2f} m",
                   f"{rep.subject['mass_kg']:.1f} kg", "Result per condition", f"{closer} followed the reference",
                   "Settings at the end", "Differences from Table I",
                   "Gain schedule version 3", "state 1 (early-mid stance): stiffness K (Nm/°) 3.84 → 4",
                   "Marked trials", f"e-stop in trial(s) {rep.trials[2].trial.id}",
                   f"e-stop during the trial ×1 (trial {rep.trials[2].trial.id})",
                   f"gains changed during trial(s) {rep.trials[3].trial.id}",
                   "Session notes", "Treadmill at 2.7 km/h; new socket.", "Subject notes"):
        assert phrase in flat, phrase
    # the routine limiters after the rare events, each with its rate per stride (a count alone says nothing)
    safety = flat[flat.index("Safety:"):flat.index("Session notes")]
    assert re.search(r"torque at its limit ×[\d ]+ \(\d+\.\d per stride; trials? [\d, ]+\)", safety), safety
    assert safety.index("e-stop during the trial") < safety.index("torque at its limit"), safety
    # no hex, JSON or variable names; the data pages (and the impedance model, not a Table I matter) come after
    for absent in ("0x", "{", "theta", "θ_K", "θ_phys", "Table IV analogue", "impedance model"):
        assert absent not in flat, absent
    if shutil.which("pdftoppm"):   # the first page, to look at (English and German)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        for lang in ("en", "de"):
            (tmp_path / f"{lang}.pdf").write_bytes(render_pdf(rep, lang=lang))
            subprocess.run(["pdftoppm", "-r", "110", "-png", "-singlefile", "-f", "1", "-l", "1",
                            str(tmp_path / f"{lang}.pdf"), str(ARTIFACTS / f"report-page1-{lang}")], check=True,
                           timeout=60)


def test_real_hardware_is_not_marked_simulated(report, tmp_path):
    rep, _, _ = report
    import dataclasses

    hw = dataclasses.replace(rep, session={**rep.session, "plant": "hardware:profile:angelaa-left"})
    assert "SIMULATED" not in render_html(hw) and "SIMULATED" in render_html(rep)
    page1 = _pdf_text(render_pdf(hw), tmp_path, "-l", "1")
    assert "SIMULATED" not in page1 and "ANGELAA prosthesis hardware, profile angelaa-left" in " ".join(page1.split())
    # sessions stored before the plant's detail: named by kind
    old = dataclasses.replace(rep, session={**rep.session, "plant": "sim"})
    assert "walking simulator (SIMULATED)" in render_html(old)
    replay = dataclasses.replace(rep, session={**rep.session, "plant": "sim:replay"})
    assert "replay walking simulator: recorded gait played back (SIMULATED)" in render_html(replay)


def test_pdf_table_headers_break_only_between_words(report, tmp_path):
    from fpdf import FPDF

    from sessions.report_content import sections
    from sessions.report_pdf import FONT, column_widths, font_files
    from sessions.report_text import Texts

    rep, _, _ = report
    pdf = FPDF(orientation="L", unit="mm", format="A4")
    for style, path in font_files().items():
        pdf.add_font(FONT, style, str(path))
    for lang in ("en", "de"):
        for _title, headers, rows in sections(rep, Texts(lang)):
            widths = column_widths(pdf, headers, rows, 7.0, pdf.epw)
            assert sum(widths) <= pdf.epw + 1e-6
            pdf.set_font(FONT, "B", 7.0)
            for h, w in zip(headers, widths, strict=True):
                assert max(pdf.get_string_width(word) for word in h.split()) <= w - 1.6, (lang, h)
    # and in the extracted text every header word of the data pages is whole
    words = set(_pdf_text(render_pdf(rep), tmp_path, "-raw").split())
    for _title, headers, _rows in sections(rep, Texts("en")):
        for h in headers:
            assert set(h.split()) <= words, h


def test_german_report_has_every_text_and_german_numbers(report):
    rep, _, _ = report
    html = render_html(rep, lang="de")
    assert html.startswith("<!doctype html><html lang=de>")
    for phrase in ("Klinische Zusammenfassung", "SIMULIERT", "Ergebnis je Bedingung", "Änderungsprotokoll",
                   "Sicherheitsereignisse", "Spindel-Steifigkeit (Nm/°)",
                   f"{rep.subject['height_m']:.2f} m".replace(".", ","), "Versuch gestartet",
                   "Zustand 3 (Schwungflexion): intrinsische Steifigkeit (Nm/°) 1,4 → 0,5",
                   "Mittel (SD), Doppelschritte"):
        assert phrase in html, phrase
    title_de = rep.plan.protocol.title_in("de")      # the protocol's own German title, not its English
    assert title_de != rep.plan.protocol.title and html_module.escape(title_de, quote=False) in html
    # one glossary with the dashboard: a stride is a "Doppelschritt", state 3 the "Schwungflexion"
    assert "Schwungbeugung" not in html and "über Schritte" not in html
    for english in ("Clinical summary", "Result per condition", "Safety events", "Audit log", "trial started",
                    "followed the reference", "spindle stiffness", "1.80 m", "Subject notes"):
        assert english not in html, english
    # no English sentence of the catalogue leaks into the German report
    from string import Formatter

    from sessions.report_text import CATALOGUE

    text = html_module.unescape(re.sub(r"<[^>]+>", " ", html))
    for key, en in CATALOGUE["en"].items():
        for lit, *_ in Formatter().parse(en):
            lit = lit.strip(" .,:;()")
            if len(lit) >= 12 and lit not in CATALOGUE["de"][key]:
                assert lit not in text, (key, lit)


def test_catalogue_has_every_key_in_german_with_the_same_placeholders():
    from string import Formatter

    from sessions.report_text import CATALOGUE, LANGS, LanguageError, Texts

    def fields(text):
        return {f for _, f, _, _ in Formatter().parse(text) if f}

    en = CATALOGUE["en"]
    for lang in LANGS:
        assert set(CATALOGUE[lang]) == set(en), set(en) ^ set(CATALOGUE[lang])
        for k, v in CATALOGUE[lang].items():
            assert v.strip() and fields(v) == fields(en[k]), (lang, k)
    with pytest.raises(LanguageError, match="en, de"):
        Texts("fr")
    assert Texts("de").num(-1234.5, 1) == "\u22121\u2009234,5" and Texts("en").num(0.5) == "0.50"


@pytest.mark.skipif(shutil.which("pdftoppm") is None and not os.environ.get("CI"),
                    reason="pdftoppm (poppler-utils) is not installed (CI installs it and runs this test)")
def test_pdf_figures_use_the_page_width(report, tmp_path):
    """Each Fig. 6 analogue spans the page: its x-axis label sits in the middle of the page, not of its left half."""
    rep, _, _ = report
    (tmp_path / "r.pdf").write_bytes(render_pdf(rep))
    box = subprocess.run(["pdftotext", "-bbox", str(tmp_path / "r.pdf"), "-"], capture_output=True, text=True,
                         check=True).stdout
    page_w = float(re.search(r'<page width="([\d.]+)"', box).group(1))
    labels = [(float(a), float(b)) for a, b in re.findall(r'<word xMin="([\d.]+)" yMin="[\d.]+" xMax="([\d.]+)" '
                                                       r'yMax="[\d.]+">cycle</word>', box)]
    assert len(labels) >= len(rep.figures)
    for x0, x1 in labels:
        assert 0.4 < (x0 + x1) / 2 / page_w < 0.6, (x0, x1, page_w)


def test_pdf_renders_to_pages(report, tmp_path):
    rep, _, _ = report
    pdf = render_pdf(rep)
    assert pdf.startswith(b"%PDF")
    (tmp_path / "r.pdf").write_bytes(pdf)
    subprocess.run(["pdftoppm", "-r", "30", "-png", str(tmp_path / "r.pdf"), str(tmp_path / "page")], check=True,
                   timeout=60)
    pages = sorted(tmp_path.glob("page*.png"))
    assert len(pages) >= 3
    assert all(p.stat().st_size > 1000 for p in pages)
    text = subprocess.run(["pdftotext", str(tmp_path / "r.pdf"), "-"], capture_output=True, text=True,
                          check=True).stdout
    assert "Table IV analogue" in text and "Table V analogue" in text and "NeurImp + HuMRAC" in text
    assert "θ*" in text and "Δ %" in text            # Unicode through the TrueType font
