"""The session report on a simulated session: Table IV/V analogues in self-contained HTML, a PDF that renders."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from sessions.records import Records
from sessions.report import build_report, render_html, render_pdf
from sessions.simulate import simulated_session
from sessions.store import open_store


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


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    records = Records(open_store(d))
    sid = simulated_session(records, d, seconds=15.0, randomise=True, seed=3)
    records.add_safety_event(sid, None, "estop", "pressed by the therapist")
    progress = []
    rep = build_report(records, sid, d, progress=lambda f, what: progress.append(f))
    return rep, progress, d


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
    table_iv = next(t for t in p.tables if t[0][:2] == ["condition", "control mode 1"])
    assert [row[0] for row in table_iv[1:]] == ["1", "2", "3"]
    delta = {row[0]: float(row[5]) for row in table_iv[1:]}
    assert delta == pytest.approx({r["condition"]: r["delta_pct"] for r in rep.table_iv}, abs=0.06)
    trials = next(t for t in p.tables if t[0][:2] == ["trial", "cond."])
    assert trials[0][11] == "falls" and [row[11] for row in trials[1:]] == [str(r.falls) for r in rep.trials]
    assert re.fullmatch(r"\d+\.\d\d \(\d+\.\d\d\), n=\d+", table_iv[1][2])
    table_v = next(t for t in p.tables if t[0][:5] == ["pair", "A", "B", "C", "D"])
    assert len(table_v) == 4 and table_v[1][1] in ("3 vs 2", "2 vs 3")
    texts = [" ".join(c for row in t for c in row) for t in p.tables]
    assert any("estop" in t and "pressed by the therapist" in t for t in texts)      # safety events
    assert any("trial.start" in t and "session.create" in t for t in texts)           # audit log
    assert any("k_MS" in t and "theta_set_deg" in t for t in texts)                   # gain snapshots
    assert "randomised (seed 3)" in html


@pytest.mark.skipif(shutil.which("pdftoppm") is None and not os.environ.get("CI"),
                    reason="pdftoppm (poppler-utils) is not installed (CI installs it and runs this test)")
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
