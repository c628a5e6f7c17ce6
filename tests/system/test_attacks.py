"""The red-team table re-run against one real ``kneetune serve``: each attack and what it gets. Each row is one
request pattern through the served API; the attacks that need a full disk, a stopped controller or six report
builds have their own tests (named in docs/safety.md section 6): `test_tuning_api.py` (a job's process dying
on a full disk), `test_stall.py` (SIGSTOP of the controller), `test_report_api.py` and ``kneetune bench
estop`` (the e-stop beside report builds).

The login row fills the loopback address's window for a minute: it has a server of its own (`own_server`).
"""

from __future__ import annotations

import time

import httpx
import pytest

from sessions.store import open_store
from sessions.tuning import TuningJobs
from tests.support.serve import PASSWORD, login

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

SUBJECT = {"code": "RT1", "height_m": 1.78, "mass_kg": 85.0, "prosthetic_side": "right",
           "amputation_level": "transfemoral", "notes": "lives alone, stairs at home"}


@pytest.fixture(scope="module")
def therapist(served):
    with httpx.Client(base_url=served.url, timeout=30) as c:
        login(c, "therapist")
        yield c


def _session(c, code: str) -> int:
    subj = c.post("/api/subjects", json={**SUBJECT, "code": code})
    assert subj.status_code == 201, subj.text
    sess = c.post("/api/sessions", json={"subject_id": subj.json()["id"], "protocol_id": "pagel2017-short"})
    assert sess.status_code == 201, sess.text
    return sess.json()["id"]


def _finished_job(served, session_id: int, mode: str, proposal: dict) -> int:
    """A finished job as its child writes it (the search itself is `test_tuning_api.py`'s)."""
    store = open_store(served.data_dir)
    try:
        jobs = TuningJobs(store)
        job = jobs.add(session_id, 1, mode, {}, "therapist")
        jobs.finish(job.id, "done", {"proposal": proposal, "predicted": {}})
        return job.id
    finally:
        store.close()


def test_tuning_job_names_only_a_proposal_of_an_open_session_for_the_running_mode(served, therapist):
    c = therapist
    sid = _session(c, "RT1")
    other = _session(c, "RT2")
    gains = c.get("/api/gains").json()
    k_i = gains["schedule"]["state1"]["k_i"]
    proposal = {"state1": {"k_i": round(k_i + 0.2, 3)}}
    running = c.get("/api/mode").json()["impedance"]
    wrong_mode = _finished_job(served, sid, "viscimp" if running == "neurimp" else "neurimp", proposal)
    r = c.put("/api/gains", headers={"If-Match": str(gains["version"])},
              json={"schedule": proposal, "reason": "attack: another mode", "tuning_job": wrong_mode})
    assert r.status_code == 422 and "but this change runs" in r.json()["detail"]["message"], r.text
    ok = _finished_job(served, sid, running, proposal)
    r = c.put("/api/gains", headers={"If-Match": str(gains["version"])},
              json={"schedule": {"state1": {"k_i": round(k_i + 0.4, 3)}}, "reason": "edited", "tuning_job": ok})
    assert r.status_code == 200, r.text
    store = open_store(served.data_dir)
    try:
        [use] = TuningJobs(store).uses_of(ok)
    finally:
        store.close()
    assert use.differs == {"state1.k_i": {"proposed": round(k_i + 0.2, 3), "applied": round(k_i + 0.4, 3)}}
    assert c.post(f"/api/sessions/{other}/close", json={"reason": "the patient is tired"}).status_code == 200
    closed = _finished_job(served, other, running, proposal)
    version = c.get("/api/gains").json()["version"]
    r = c.put("/api/gains", headers={"If-Match": str(version)},
              json={"schedule": proposal, "reason": "attack: closed session", "tuning_job": closed})
    assert r.status_code == 422 and "closed" in r.json()["detail"]["message"]
    assert c.get("/api/gains").json()["version"] == version


def test_absurd_jobs_negative_indices_and_repeated_cancels_are_refused_without_a_trace(served, therapist):
    c = therapist
    sid = _session(c, "RT3")
    days = {"session_id": sid, "evaluations": 5000, "seeds": 20, "seconds": 300, "heldout_seconds": 300}
    r = c.post("/api/tuning/jobs", json=days)
    assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] == "evaluations", r.text
    assert c.get(f"/api/sessions/{sid}/questionnaire/-1").status_code == 422
    tiny = {"session_id": sid, "evaluations": 400, "seeds": 1, "heldout_seeds": 1, "seconds": 2, "heldout_seconds": 2}
    r = c.post("/api/tuning/jobs", json=tiny)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    codes = [c.post(f"/api/tuning/jobs/{job_id}/cancel").status_code for _ in range(60)]
    assert codes[0] == 200 and set(codes[1:]) <= {409}, codes
    cancels = [e for e in c.get("/api/audit", params={"action": "tuning.cancel", "limit": 1000}).json()
               if f"tuning job {job_id}" in e["detail"]]
    assert len(cancels) == 1
    deadline = time.monotonic() + 60
    while (job := c.get(f"/api/tuning/jobs/{job_id}").json())["state"] == "running":
        assert time.monotonic() < deadline, job
        time.sleep(0.5)
    assert job["state"] == "cancelled"


def test_a_viewer_reads_no_note_text_anywhere(served, therapist):
    sid = _session(therapist, "RT4")
    assert therapist.put(f"/api/sessions/{sid}/notes", json={"text": "cried after the trial", "reason": "x"}).is_success
    with httpx.Client(base_url=served.url, timeout=30) as viewer:
        login(viewer, "viewer")
        bodies = [viewer.get(p).text for p in ("/api/subjects", "/api/sessions", f"/api/sessions/{sid}",
                                               "/api/audit?limit=1000")]
    assert all(r for r in bodies)
    assert not any("stairs at home" in b or "cried" in b for b in bodies)


def test_a_stolen_device_cookie_with_text_appended_gets_five_guesses_a_minute(own_server):
    with httpx.Client(base_url=own_server.url, timeout=30) as owner:
        assert owner.post("/api/auth/login", json={"username": "admin", "password": PASSWORD}).status_code == 200
        stolen = owner.cookies.get("kneetune_device")
    assert stolen
    codes = []
    for i in range(12):
        with httpx.Client(base_url=own_server.url, timeout=30) as thief:
            thief.cookies.set("kneetune_device", f"{stolen}~junk{i}", path="/api/auth")
            codes.append(thief.post("/api/auth/login", json={"username": "admin", "password": f"guess{i}"})
                         .status_code)
    assert codes[:5] == [401] * 5 and set(codes[5:]) == {429}, codes
