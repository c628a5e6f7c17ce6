"""Report and archive jobs over the API: a German report by ``lang``, the archive built in the background with
progress to done, and clear 4xx for a wrong language or job; builds run one at a time in their own process
while the e-stop answers at once."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import time
import zipfile

import pytest

from sessions.clinic import Clinic
from sessions.simulate import simulated_session
from tests.support.clinical import make_client
from tests.support.fakes import login


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    d = tmp_path_factory.mktemp("reportapi")
    c, _ctl = make_client(d)
    c.session_id = simulated_session(Clinic(c.app.state.store), d, seconds=4.0)
    return c


def _until_done(client, url: str) -> tuple[dict, list[float]]:
    seen, deadline = [], time.monotonic() + 180   # the build process starts on first use
    job = client.get(url).json()
    while job["state"] == "running" and time.monotonic() < deadline:
        seen.append(job["progress"])
        time.sleep(0.01)
        job = client.get(url).json()
    return job, seen


def test_a_german_report_is_built_by_lang_and_checked_on_download(client):
    r = client.post(f"/api/sessions/{client.session_id}/report?lang=de", json={})
    assert r.status_code == 202 and r.json()["lang"] == "de"
    job, _ = _until_done(client, f"/api/reports/{r.json()['id']}")
    assert job["state"] == "done", job
    html = client.get(f"/api/reports/{job['id']}/report.html").text
    assert "<html lang=de>" in html and "Klinische Zusammenfassung" in html and "SIMULIERT" in html
    assert client.get(f"/api/reports/{job['id']}/report.pdf?lang=de").content.startswith(b"%PDF")
    r = client.get(f"/api/reports/{job['id']}/report.html?lang=en")
    assert r.status_code == 409 and "built in German" in r.json()["detail"] and "lang=en" in r.json()["detail"]
    r = client.post(f"/api/sessions/{client.session_id}/report?lang=fr", json={})
    assert r.status_code == 422 and "lang" in r.text
    default = client.post(f"/api/sessions/{client.session_id}/report", json={}).json()
    assert default["lang"] == "en"


def test_the_archive_is_a_background_job_with_progress_to_done(client):
    r = client.post(f"/api/sessions/{client.session_id}/archive")
    assert r.status_code == 202
    job = r.json()
    assert job["kind"] == "archive" and job["state"] in ("running", "done")
    job, seen = _until_done(client, f"/api/archives/{job['id']}")
    assert job["state"] == "done" and job["progress"] == 1.0 and job["what"] == "done", job
    assert seen == sorted(seen)
    z = client.get(f"/api/archives/{job['id']}/archive.zip")
    assert z.status_code == 200 and z.headers["content-type"] == "application/zip"
    names = zipfile.ZipFile(io.BytesIO(z.content)).namelist()
    assert "session.json" in names and sum(n.endswith(".csv") for n in names) == 6
    # an archive job is not a report job, and the other way round
    assert client.get(f"/api/reports/{job['id']}").status_code == 404
    assert client.get("/api/archives/nope/archive.zip").status_code == 404
    assert client.post("/api/sessions/999/archive").status_code == 404
    audit = client.get("/api/audit", params={"limit": 50}).json()
    assert any(e["action"] == "export.deidentified" for e in audit)


def test_archive_progress_reaches_every_trial():
    import tempfile

    from sessions.export import deidentified_archive
    from sessions.store import open_store

    with tempfile.TemporaryDirectory() as d:
        clinic = Clinic(open_store(d))
        sid = simulated_session(clinic, d, seconds=2.0)
        seen = []
        deidentified_archive(clinic, sid, d, progress=lambda f, what: seen.append((f, what)))
        assert [w for _, w in seen][1:7] == [f"trial {t.id}" for t in clinic.trials(sid)]
        assert seen[-1] == (1.0, "done") and [f for f, _ in seen] == sorted(f for f, _ in seen)


def test_viewers_cannot_build_or_fetch_archives(client):
    job = client.post(f"/api/sessions/{client.session_id}/archive").json()
    login(client, "viewer")
    try:
        assert client.post(f"/api/sessions/{client.session_id}/archive").status_code == 403
        assert client.get(f"/api/archives/{job['id']}").status_code == 403
        assert client.get(f"/api/archives/{job['id']}/archive.zip").status_code == 403
    finally:
        login(client, "therapist")


def test_six_builds_at_once_run_one_at_a_time_in_their_own_process_and_the_estop_never_waits(client):
    jobs = client.app.state.report_jobs
    ids = [client.post(f"/api/sessions/{client.session_id}/report", json={}).json()["id"] for _ in range(6)]
    latency_s, builders, policies, overlap = [], set(), set(), 0
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        states = [client.get(f"/api/reports/{i}").json() for i in ids]
        if all(s["state"] != "running" for s in states):
            break
        # in-process, microseconds apart: a sweep over HTTP could read one build before it ended and the next after
        # it began; mid-build means neither queued (0) nor finishing (1)
        snap = [jobs.get(i) for i in ids]
        overlap = max(overlap, sum(1 for j in snap if j.state == "running" and 0 < j.progress < 1))
        if (pid := jobs.worker.pid()) is not None:
            builders.add(pid)
            with contextlib.suppress(OSError):   # the child may just have exited
                policies.add(os.sched_getscheduler(pid))
        t0 = time.perf_counter()
        assert client.post("/api/estop").status_code == 200
        latency_s.append(time.perf_counter() - t0)
        time.sleep(0.05)
    assert [s["state"] for s in states] == ["done"] * 6, states
    assert overlap == 1                                   # one build at a time, the others queued
    assert os.getpid() not in builders and builders
    # only the CPU the API and the loop leave, unless every core was busy (then at niceness 10: see below)
    assert os.SCHED_IDLE in policies and (policies == {os.SCHED_IDLE} or jobs.worker.lifted)
    latency_s.sort()
    # generous for a loaded 2-core machine: in-process builds made it seconds (`kneetune bench estop` measures)
    assert len(latency_s) >= 5 and latency_s[int(0.99 * (len(latency_s) - 1))] < 1.0, latency_s


def test_a_build_starved_by_busy_cores_is_built_again_at_a_higher_priority_and_ends(client):
    """SCHED_IDLE gets only CPU nobody else wants: with every core busy it would never finish."""
    jobs = client.app.state.report_jobs
    lifted = jobs.worker.lifted
    busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        r = client.post(f"/api/sessions/{client.session_id}/report", json={})
        assert r.status_code == 202
        url, whats = f"/api/reports/{r.json()['id']}", set()
        deadline, job, seen = time.monotonic() + 240, r.json(), []
        while job["state"] == "running" and time.monotonic() < deadline:
            seen.append(job["progress"])
            whats.add(job["what"])
            time.sleep(0.2)
            job = client.get(url).json()
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert job["state"] == "done", job
    assert jobs.worker.lifted > lifted and "every core is busy: building again at a higher priority" in whats
    assert seen == sorted(seen)                           # the build started again, its progress did not go back
