"""Benchmarks of the clinical side: ``kneetune bench report`` and ``kneetune bench recorder`` (JSON)."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse


def report_time(trials_s: float = 120.0, lang: str = "en") -> dict[str, Any]:
    """Time the report of a simulated session of 6 trials x ``trials_s`` (Table III, 2 min each).

    The session (simulation, recordings) is made first and not timed. Timed, in this process
    and from cold (imports of fpdf2 and its TrueType font included): reading and analysing the
    six recordings, the HTML and the PDF in language ``lang``. A second, warm build is timed too.

    Returns
    -------
    dict
        ``build_s``, ``html_s``, ``pdf_s``, ``total_s`` (cold), ``warm_total_s``, sizes and counts.
    """
    from .clinic import Clinic
    from .simulate import simulated_session
    from .store import open_store

    with tempfile.TemporaryDirectory(prefix="kneetune-bench-") as d:
        clinic = Clinic(open_store(d))
        t0 = time.perf_counter()
        sid = simulated_session(clinic, d, seconds=trials_s)
        made_s = time.perf_counter() - t0
        samples = sum(os.path.getsize(p) for p in Path(d, "recordings").glob("*.ktrec"))
        from .report import build_report
        from .report_html import render_html
        from .report_pdf import render_pdf

        out = {}
        for run in ("cold", "warm"):
            t0 = time.perf_counter()
            rep = build_report(clinic, sid, d)
            t1 = time.perf_counter()
            html = render_html(rep, lang=lang)
            t2 = time.perf_counter()
            pdf = render_pdf(rep, lang=lang)
            t3 = time.perf_counter()
            out[run] = (t1 - t0, t2 - t1, t3 - t2, t3 - t0, len(html), len(pdf))
        strides = sum(r.analysis.n_strides for r in rep.trials if r.analysis)
        b, h, p, tot, nh, npdf = out["cold"]
        return {"trials": len(rep.trials), "seconds_per_trial": trials_s, "lang": lang,
                "samples": int(sum(len(r.recording.records) for r in rep.trials if r.recording)), "strides": strides,
                "recording_bytes": samples, "build_s": round(b, 3), "html_s": round(h, 3), "pdf_s": round(p, 3),
                "total_s": round(tot, 3), "warm_total_s": round(out["warm"][3], 3), "html_bytes": nh,
                "pdf_bytes": npdf, "simulation_not_timed_s": round(made_s, 1), "target": "total_s <= 5"}


def _publish(name: str, seconds: float, trial_id: int) -> None:
    """Publish one record per ms, tagged with ``trial_id`` (a stand-in controller)."""
    from controller.law.frames import Command, SensorFrame
    from controller.runtime.ipc import RingWriter, Segment

    seg = Segment.attach(name)
    w = RingWriter(seg)
    f, c = SensorFrame(), Command()
    t0 = time.monotonic()
    tick = 0
    while tick < seconds * 1000:
        while tick < (time.monotonic() - t0) * 1000:
            f.t_ns = time.monotonic_ns()
            f.knee_angle_deg = float(tick % 1000) * 0.05
            w.publish(tick, f, c, 4, 1, trial_id, 0, 1_000_000, 5000, 0)
            tick += 1
        time.sleep(0.0005)
    del w
    seg.close()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def recorder_cpu(seconds: float = 20.0) -> dict[str, Any]:
    """CPU share of the recorder process writing a 1 kHz trial (a real `sessions.recorder` child).

    A stand-in controller process publishes one record per ms into a real segment, all tagged
    with a running trial; the recorder writes and fsyncs every 50 ms. Its user + system CPU time
    is read from ``/proc`` over ``seconds`` after a 3 s warm-up.
    """
    from controller.runtime.ipc import Segment

    from .recording import read_recording, recording_path

    seg = Segment.create(n_slots=1 << 15)
    with tempfile.TemporaryDirectory(prefix="kneetune-bench-") as d:
        pub = mp.get_context("spawn").Process(target=_publish, args=(seg.name, seconds + 5.0, 1), daemon=True)
        pub.start()
        env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
        rec = subprocess.Popen([sys.executable, "-m", "sessions.recorder", "--shm", seg.name, "--data-dir", d],
                               env=env, stderr=subprocess.DEVNULL)
        try:
            time.sleep(3.0)
            c0, t0 = _cpu_s(rec.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = _cpu_s(rec.pid), time.monotonic()
            status = json.loads((Path(d) / "recordings" / "recorder.json").read_text())
        finally:
            rec.terminate()
            rec.wait()
            pub.join(10)
            if pub.is_alive():
                pub.kill()
            seg.close()
            seg.unlink()
        r = read_recording(recording_path(d, 1))
        size = os.path.getsize(recording_path(d, 1))
    share = (c1 - c0) / (t1 - t0)
    return {"cpu_percent_of_one_core": round(100 * share, 2), "measured_s": round(t1 - t0, 2),
            "records_written": len(r.records), "lost": int(r.lost_total), "polls": status["polls"],
            "period_ms": 50, "file_bytes_per_record": round(size / max(1, len(r.records)), 1),
            "target": "cpu_percent_of_one_core <= 5"}


def report(args: argparse.Namespace) -> int:
    """``kneetune bench report``."""
    print(json.dumps(report_time(args.trial_seconds, args.lang), indent=1))
    return 0


def recorder(args: argparse.Namespace) -> int:
    """``kneetune bench recorder``."""
    print(json.dumps(recorder_cpu(args.seconds), indent=1))
    return 0
