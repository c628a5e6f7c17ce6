"""``/api/tuning/jobs`` over a real SQLite file, the real search (`controller.tune.run_study`, tiny options)
in a real child process: progress and result, one at a time, cancel stops the child, roles, bad input,
the hardware-trial rule, a proposal applied only through ``PUT /api/gains`` (audited, linked, in the report)."""

from __future__ import annotations

import os
import time

import pytest

from controller.law.params import GainSchedule, merge_schedule, parse
from server.app import create_app
from server.routes.tuning import trial_refusal
from server.settings import Settings
from sessions.clinic import Clinic
from sessions.models import Trial
from sessions.report import build_report
from sessions.report_content import sections
from sessions.report_html import render_html
from sessions.report_pdf import render_pdf
from sessions.report_text import Texts
from sessions.store import open_store
from sessions.tuning import TuningJobs
from tests.support.clinical import QUICK_PROTOCOL, SUBJECT, make_client, write_protocol
from tests.support.disk import fill, small_tmpfs
from tests.support.fakes import login

#: A search of a few seconds of CPU.
TINY = {"evaluations": 2, "seeds": 1, "heldout_seeds": 1, "seconds": 3.0, "heldout_seconds": 3.0}
#: ViscImp with a late swing damped so hard the knee hardly extends (`HEAVY_SWING`): on this subject the
#: start costs about 170 and one CMA-ES generation after it finds candidates near 50, so a proposal comes
#: out on any machine (from Table I's ViscImp the best of 13 is within the walks' noise of the start).
PROPOSING = {**TINY, "mode": "viscimp", "evaluations": 13}
HEAVY_SWING = {"state4": {"B": 0.6}}
JOB_TIMEOUT_S = 180.0


@pytest.fixture
def client(tmp_path):
    write_protocol(tmp_path, QUICK_PROTOCOL)
    c, ctl = make_client(tmp_path)
    c.app.state.settings = Settings(data_dir=tmp_path, shm_name=None, tuning_workers=1)   # whatever the cores
    c.ctl = ctl
    c.data_dir = tmp_path
    yield c
    c.app.state.tuning_runner.stop_all()


def _session(client, **subject) -> int:
    r = client.post("/api/subjects", json={**SUBJECT, **subject})
    assert r.status_code == 201, r.text
    r = client.post("/api/sessions", json={"subject_id": r.json()["id"], "protocol_id": "quick"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _wait(client, job_id: int, timeout_s: float = JOB_TIMEOUT_S) -> tuple[dict, list[dict]]:
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/api/tuning/jobs/{job_id}").json()
        seen.append(job)
        if job["state"] != "running":
            return job, seen
        time.sleep(0.2)
    raise TimeoutError(seen[-1])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
def test_a_tiny_job_reports_progress_and_a_proposal_within_bounds_and_applies_nothing(client):
    sid = _session(client)
    r = client.put("/api/gains", headers={"If-Match": '"1"'}, json={"schedule": HEAVY_SWING, "reason": "a test"})
    assert r.status_code == 200, r.text
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **PROPOSING})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["state"] == "running" and job["mode"] == "viscimp" and job["options"]["workers"] == 1
    assert job["options"]["height_m"] == SUBJECT["height_m"] and job["options"]["start"]["version"] == 2
    job, seen = _wait(client, job["id"])
    assert job["state"] == "done", job["error"]
    assert job["done"] == job["total"] == 13 and all(s["done"] <= 13 for s in seen)
    res = job["result"]
    assert res["cancelled"] is False and res["proposal"] and res["no_proposal"] is None
    assert res["start"]["version"] == 2 and res["start"]["state4"]["B"] == 0.6   # what ran when it started
    # the changes ranked by their effect; the proposal holds those that matter
    effects = [c["effect_cost"] for c in res["changes"]]
    assert effects == sorted(effects, reverse=True)
    assert {(c["state"], c["name"]) for c in res["changes"] if c["in_proposal"]} == \
        {(s, f) for s, fs in res["proposal"].items() for f in fs}
    assert res["study"]["name"] == job["options"]["study_name"] and (client.data_dir / "tuning.db").exists()
    for which in ("start", "proposal"):
        p = res["predicted"][which]
        assert p["walks"] >= 1 and p["stance_rmse_deg"]["mean"] > 0
    # inside the bounds: the running schedule with the proposal merged is a valid schedule
    parse(GainSchedule, merge_schedule(GainSchedule(), res["proposal"], 2))
    # the job changed nothing: the controller still runs version 2, nothing more was sent
    assert client.get("/api/gains").json()["version"] == 2
    assert sum(c["op"] == "set_schedule" for c in client.ctl.sent) == 1
    starts = [e for e in client.get("/api/audit").json() if e["action"] == "tuning.start"]
    assert len(starts) == 1 and starts[0]["new"]["job"] == job["id"] and starts[0]["user"] == "therapist"
    assert [j["id"] for j in client.get(f"/api/tuning/jobs?session_id={sid}").json()] == [job["id"]]

    # the therapist applies it (the dashboard's path): audited with the job's reason, linked, in the report;
    # for the mode it was tuned in (NeurImp runs: the change switches to ViscImp with it)
    reason = f"suggested by tuning job {job['id']}"
    r = client.put("/api/gains", headers={"If-Match": '"2"'}, json={"schedule": res["proposal"], "reason": reason,
                                                                    "tuning_job": job["id"]})
    assert r.status_code == 422 and "tuned viscimp, but this change runs neurimp" in r.text
    r = client.put("/api/gains", headers={"If-Match": '"2"'},
                   json={"schedule": {**res["proposal"], "impedance": "viscimp"}, "reason": reason,
                         "tuning_job": job["id"]})
    assert r.status_code == 200, r.text
    version = r.json()["version"]
    entry = next(e for e in client.get("/api/audit").json() if e["action"] == "gains")
    assert entry["reason"] == reason and entry["applied"] and entry["user"] == "therapist"
    assert client.get(f"/api/tuning/jobs/{job['id']}").json()["uses"][0]["schedule_version"] == 3
    [(used, use)] = TuningJobs(client.app.state.store).uses(sid)
    assert used.id == job["id"] and use.audit_id == entry["id"] and use.schedule_version == version == 3
    rep = build_report(Clinic(client.app.state.store), sid, client.data_dir)
    tx = Texts("en")
    [rows] = [rows for title, _, rows in sections(rep, tx) if title == tx("sec_suggestions")]
    assert rows[0][0] == str(job["id"]) and rows[0][6] == "therapist" and rows[0][7] == "v3" and rows[0][8] == reason
    html = render_html(rep, lang="de")
    assert reason in html and f"Auftrag {job['id']} (ViscImp) angewendet von therapist" in html
    assert render_pdf(rep).startswith(b"%PDF")


@pytest.mark.slow
def test_one_at_a_time_cancel_stops_the_child_and_roles(client):
    sid = _session(client)
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 5000})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    assert r.json()["mode"] == "neurimp"     # the running mode
    again = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert again.status_code == 409 and f"tuning job {job_id} is running" in again.json()["detail"]
    login(client, "viewer")
    assert client.get(f"/api/tuning/jobs/{job_id}").status_code == 200
    assert client.post(f"/api/tuning/jobs/{job_id}/cancel").status_code == 403
    assert client.post("/api/tuning/jobs", json={"session_id": sid, **TINY}).status_code == 403
    login(client, "therapist")
    runner = client.app.state.tuning_runner
    pid = runner.pid(job_id)
    assert pid is not None and _alive(pid)
    r = client.post(f"/api/tuning/jobs/{job_id}/cancel")
    assert r.status_code == 200 and r.json()["cancel_by"] == "therapist"
    job, _ = _wait(client, job_id, timeout_s=60)
    assert job["state"] == "cancelled" and (job["result"] is None or job["result"]["proposal"] is None)
    deadline = time.monotonic() + 30
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)
    assert client.post(f"/api/tuning/jobs/{job_id}/cancel").status_code == 409
    assert [e["action"] for e in client.get("/api/audit").json()][:2] == ["tuning.cancel", "tuning.start"]
    # a cancelled job's (absent) proposal cannot be applied; neither can an unknown job's
    for bad in (job_id, 999):
        r = client.put("/api/gains", headers={"If-Match": '"1"'},
                       json={"schedule": {"state1": {"k_i": 2.0}}, "reason": "x", "tuning_job": bad})
        assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] == "tuning_job", r.text
    assert client.get("/api/gains").json()["version"] == 1


def test_a_child_that_does_not_stop_in_time_is_terminated_with_its_pool(client):
    client.app.state.tuning_runner.cancel_grace_s = 0.0   # no batch boundary is reached in time
    sid = _session(client)
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 5000})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    pid = client.app.state.tuning_runner.pid(job_id)
    assert client.post(f"/api/tuning/jobs/{job_id}/cancel").status_code == 200
    job, _ = _wait(client, job_id, timeout_s=30)
    assert job["state"] == "cancelled" and job["result"] is None and "stopped before" in job["error"]
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)
    with pytest.raises(ProcessLookupError):
        os.killpg(pid, 0)      # nothing of its process group is left


def test_bad_input_is_4xx_and_starts_nothing(client):
    tall = _session(client, code="T01", height_m=2.3)
    r = client.post("/api/tuning/jobs", json={"session_id": tall, **TINY})
    assert r.status_code == 422 and "outside the virtual patient's range 1.4-2.1 m" in r.json()["detail"]["message"]
    light = _session(client, code="T02", mass_kg=35)
    r = client.post("/api/tuning/jobs", json={"session_id": light, **TINY})
    assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] == "subject.mass_kg"
    sid = _session(client, code="T03")
    for body in ({"session_id": sid, "evaluations": 1}, {"session_id": sid, "mode": "pid"},
                 {"session_id": sid, "seconds": "long"}, {"session_id": sid, "workers": 8}, {}):
        r = client.post("/api/tuning/jobs", json=body)
        assert r.status_code == 422, (body, r.text)
    assert client.post("/api/tuning/jobs", json={"session_id": 12345}).status_code == 404
    assert client.get("/api/tuning/jobs/12345").status_code == 404
    assert client.post(f"/api/sessions/{sid}/close", json={"reason": "the patient is tired"}).status_code == 200
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 409 and "closed" in r.json()["detail"]
    assert client.get("/api/tuning/jobs").json() == []
    assert not [e for e in client.get("/api/audit").json() if e["action"].startswith("tuning")]


def _trial(tid: int = 7) -> Trial:
    return Trial(id=tid, session_id=1, step_index=0, condition="1", slot=1, control_mode="neurimp",
                 impedance="neurimp", humrac=False, speed_m_s=0.75, schedule={}, config={}, started_at=0.0,
                 ended_at=None, status="running", recording="", started_by="t")


def test_the_hardware_trial_rule():
    assert trial_refusal("sim", _trial(), confirmed=False) is None          # the simulator: no patient at stake
    assert trial_refusal("hardware", None, confirmed=False) is None         # no trial records
    why = trial_refusal("hardware", _trial(7), confirmed=False)
    assert "trial 7 is recording" in why and "1 kHz" in why
    assert trial_refusal("hardware", _trial(7), confirmed=True) is None


def test_a_hardware_trial_refuses_the_start_unless_confirmed(client):
    sid = _session(client)
    client.app.state.settings = Settings(data_dir=client.data_dir, shm_name=None, plant="hardware", tuning_workers=1)
    t = client.post(f"/api/sessions/{sid}/trials", json={"step_index": 0})
    assert t.status_code == 201, t.text
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 409 and r.json()["detail"]["confirm"] == "confirm_during_trial"
    assert "1 kHz" in r.json()["detail"]["message"] and client.get("/api/tuning/jobs").json() == []
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "confirm_during_trial": True})
    assert r.status_code == 202, r.text
    start = next(e for e in client.get("/api/audit").json() if e["action"] == "tuning.start")
    assert start["new"]["during_trial"] is True
    assert client.post(f"/api/tuning/jobs/{r.json()['id']}/cancel").status_code == 200


def test_a_job_running_when_the_server_died_is_interrupted_at_start_up(tmp_path):
    store = open_store(tmp_path)
    r = Clinic(store)
    sid = _session_in(r)
    job = TuningJobs(store).add(sid, 1, "neurimp", {}, "anna")
    store.close()
    app = create_app(Settings(data_dir=tmp_path, shm_name=None, view_3d=False))
    again = TuningJobs(app.state.store).job(job.id)
    assert again.state == "interrupted" and "start it again" in again.error
    app.state.store.close()


def _session_in(r: Clinic) -> int:
    from sessions.models import SessionIn, SubjectIn
    from sessions.protocol import builtin_protocols, make_plan

    subj = r.add_subject(SubjectIn(**{k: v for k, v in SUBJECT.items() if k != "notes"}), "anna")
    plan = make_plan(builtin_protocols()["pagel2017"])
    return r.add_session(SessionIn(subject_id=subj.id), plan.model_dump(mode="json"), "anna", "sim").id


def test_the_routes_range_is_the_virtual_patients():
    from controller.law.params import field_bounds
    from controller.sim.patient.plant import PatientOptions
    from server.routes.tuning import HEIGHT_RANGE_M, MASS_RANGE_KG

    assert field_bounds(PatientOptions, "height_m") == HEIGHT_RANGE_M
    assert field_bounds(PatientOptions, "mass_kg") == MASS_RANGE_KG


def test_a_hardware_trial_beside_a_running_job_needs_the_confirmation_and_names_the_job(client):
    from server.routes.trials import tuning_refusal

    assert tuning_refusal("sim", 3, confirmed=False) is None
    assert tuning_refusal("hardware", None, confirmed=False) is None
    assert "tuning job 3 is running" in tuning_refusal("hardware", 3, confirmed=False)
    sid = _session(client)
    client.app.state.settings = Settings(data_dir=client.data_dir, shm_name=None, plant="hardware", tuning_workers=1)
    job = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 400})
    assert job.status_code == 202, job.text
    try:
        t = client.post(f"/api/sessions/{sid}/trials", json={"step_index": 0})
        assert t.status_code == 409 and t.json()["detail"]["confirm"] == "confirm_tuning_job"
        assert f"tuning job {job.json()['id']} is running" in t.json()["detail"]["message"]
        assert client.get(f"/api/sessions/{sid}").json()["trials"] == []
        t = client.post(f"/api/sessions/{sid}/trials", json={"step_index": 0, "confirm_tuning_job": True})
        assert t.status_code == 201, t.text
        start = next(e for e in client.get("/api/audit").json() if e["action"] == "trial.start")
        assert start["new"]["beside_tuning_job"] == job.json()["id"]
    finally:
        client.post(f"/api/tuning/jobs/{job.json()['id']}/cancel")


@pytest.fixture
def disk_client(tmp_path):
    with small_tmpfs(tmp_path, "64m") as mnt:
        write_protocol(mnt, QUICK_PROTOCOL)
        c, _ = make_client(mnt)
        c.app.state.settings = Settings(data_dir=mnt, shm_name=None, tuning_workers=1)
        c.data_dir = mnt
        yield c
        c.app.state.tuning_runner.stop_all()
        c.app.state.store.close()


@pytest.mark.slow
def test_a_job_whose_process_dies_on_a_full_disk_ends_failed_when_the_disk_returns(disk_client, capfd):
    client = disk_client
    sid = _session(client)
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 5000})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    pid = client.app.state.tuning_runner.pid(job_id)
    filler = client.data_dir / "filler"
    fill(filler)
    try:
        deadline = time.monotonic() + 90   # its next progress write fails and the study raises
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(pid), "the child kept running on a full disk"
        deadline = time.monotonic() + 10
        while "cannot be written yet" not in (err := capfd.readouterr().err) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert f"tuning job {job_id} ended but its end cannot be written yet" in err
        assert TuningJobs(client.app.state.store).job(job_id).state == "running"   # nothing could be written
    finally:
        os.unlink(filler)
    job, _ = _wait(client, job_id, timeout_s=10)     # retried once the disk has room
    assert job["state"] == "failed" and "exit code" in job["error"], job
    assert "OperationalError" in job["error"] or "full" in job["error"], job["error"]
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 202, r.text
    client.post(f"/api/tuning/jobs/{r.json()['id']}/cancel")


def test_a_running_row_without_a_child_fails_and_blocks_nothing(client):
    sid = _session(client)
    tuning = TuningJobs(client.app.state.store)
    orphan = tuning.add(sid, 1, "neurimp", {}, "therapist")   # its child never started (or its end was lost)
    assert client.get(f"/api/tuning/jobs/{orphan.id}").json()["state"] == "failed"
    assert "start the job again" in tuning.job(orphan.id).error
    orphan = tuning.add(sid, 1, "neurimp", {}, "therapist")
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 400})
    assert r.status_code == 202, r.text
    assert tuning.job(orphan.id).state == "failed"
    job_id = r.json()["id"]
    assert client.get(f"/api/tuning/jobs/{job_id}").json()["state"] == "running"   # its own child: not reaped
    client.post(f"/api/tuning/jobs/{job_id}/cancel")


def _done_job(client, sid: int, mode: str, proposal: dict) -> int:
    tuning = TuningJobs(client.app.state.store)
    job = tuning.add(sid, 1, mode, {}, "therapist")
    tuning.finish(job.id, "done", {"proposal": proposal, "predicted": {}})
    return job.id


def _put(client, change: dict, job_id: int):
    version = client.get("/api/gains").json()["version"]
    return client.put("/api/gains", headers={"If-Match": str(version)},
                      json={"schedule": change, "reason": "from the suggestion", "tuning_job": job_id})


def test_a_change_names_only_a_proposal_of_an_open_session_for_the_running_mode_and_records_its_differences(client):
    sid = _session(client)
    k_i = GainSchedule().state1.k_i
    proposal = {"state1": {"k_i": round(k_i + 0.5, 3)}}
    as_proposed = _done_job(client, sid, "neurimp", proposal)
    r = _put(client, proposal, as_proposed)
    assert r.status_code == 200, r.text
    [(_, use)] = TuningJobs(client.app.state.store).uses(sid)
    assert use.job_id == as_proposed and use.differs == {}

    otherwise = _done_job(client, sid, "neurimp", proposal)
    r = _put(client, {"state1": {"k_i": round(k_i + 0.7, 3)}, "state2": {"K": 2.5}}, otherwise)
    assert r.status_code == 200, r.text
    use = TuningJobs(client.app.state.store).uses_of(otherwise)[0]
    assert use.differs == {"state1.k_i": {"proposed": round(k_i + 0.5, 3), "applied": round(k_i + 0.7, 3)},
                           "state2.K": {"proposed": None, "applied": 2.5}}
    rep = build_report(Clinic(client.app.state.store), sid, client.data_dir)
    tx = Texts("en")
    [rows] = [rows for title, _, rows in sections(rep, tx) if title == tx("sec_suggestions")]
    assert rows[0][8] == "from the suggestion"
    assert "applied otherwise than proposed" in rows[1][8] and "state 1 k_i" in rows[1][8] and "state 2 K" in rows[1][8]

    version = client.get("/api/gains").json()["version"]
    other_mode = _done_job(client, sid, "viscimp", proposal)
    other = _session(client, code="S02")
    other_session = _done_job(client, other, "neurimp", proposal)
    closed = _session(client, code="S03")
    of_closed = _done_job(client, closed, "neurimp", proposal)
    assert client.post(f"/api/sessions/{closed}/close", json={"reason": "the patient is tired"}).status_code == 200
    t = client.post(f"/api/sessions/{sid}/trials", json={"step_index": 0})
    assert t.status_code == 201, t.text
    for job_id, why in ((other_mode, "tuned viscimp, but this change runs neurimp"),
                        (other_session, f"trial {t.json()['id']} of session {sid} is recording"),
                        (of_closed, "which is closed")):
        r = _put(client, proposal, job_id)
        assert r.status_code == 422 and why in r.json()["detail"]["message"], r.text
        assert r.json()["detail"]["problems"][0]["field"] == "tuning_job"
    assert client.get("/api/gains").json()["version"] == version      # nothing was applied
    assert [u.job_id for _, u in TuningJobs(client.app.state.store).uses(sid)] == [as_proposed, otherwise]


def test_more_workers_than_the_cores_minus_one_refuse_a_start_on_the_hardware_and_warn_on_the_simulator(client):
    from server.routes.tuning import workers_refusal
    from server.tuning_runner import default_workers

    limit = default_workers()
    assert workers_refusal(None, None) is None and workers_refusal(limit, None) is None
    assert workers_refusal(limit + 1, "ray://lab:10001") is None      # the walks run on the cluster
    assert f"KNEETUNE_TUNING_WORKERS is {limit + 1}" in workers_refusal(limit + 1, None)
    sid = _session(client)
    client.app.state.settings = Settings(data_dir=client.data_dir, shm_name=None, tuning_workers=limit + 1,
                                         plant="hardware")
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 409 and "kept for the 1 kHz control loop" in r.json()["detail"], r.text
    assert client.get("/api/tuning/jobs").json() == []
    assert not [e for e in client.get("/api/audit").json() if e["action"].startswith("tuning")]
    # the simulator has no patient at stake: the job runs, saying why it may disturb the loop
    client.app.state.settings = Settings(data_dir=client.data_dir, shm_name=None, tuning_workers=limit + 1)
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 202 and "kept for the 1 kHz control loop" in r.json()["warning"], r.text
    assert client.post(f"/api/tuning/jobs/{r.json()['id']}/cancel").status_code == 200


def test_a_second_cancel_is_409_and_audited_once_and_a_job_too_long_is_refused(client):
    sid = _session(client)
    r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY, "evaluations": 5000})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    assert client.post(f"/api/tuning/jobs/{job_id}/cancel").status_code == 200
    again = [client.post(f"/api/tuning/jobs/{job_id}/cancel") for _ in range(3)]
    assert all(a.status_code == 409 and "being cancelled already (by therapist)" in a.json()["detail"]
               for a in again), [a.text for a in again]
    assert [e["action"] for e in client.get("/api/audit").json()].count("tuning.cancel") == 1
    _wait(client, job_id, timeout_s=60)
    days = {"session_id": sid, "evaluations": 5000, "seeds": 20, "seconds": 300, "heldout_seconds": 300}
    r = client.post("/api/tuning/jobs", json=days)
    assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] == "evaluations"
    assert "30,000,000 s of simulated walking" in r.json()["detail"]["message"] or "s of simulated" in r.text
    assert [j["id"] for j in client.get("/api/tuning/jobs").json()] == [job_id]


def test_a_commit_the_full_disk_refuses_is_503_saying_so_not_a_rollback_error(disk_client):
    client = disk_client
    sid = _session(client)
    filler = client.data_dir / "filler"
    fill(filler)
    try:
        codes = []
        for i in range(20):      # some statements still fit a page of the WAL: write until one is refused
            r = client.put(f"/api/sessions/{sid}/notes", json={"text": "x" * 1900 + str(i), "reason": "full"})
            codes.append(r.status_code)
            if r.status_code != 200:
                break
        assert r.status_code == 503, codes
        assert "rollback" not in r.text and "free space" in r.text, r.text
        r = client.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
        assert r.status_code == 503 and "rollback" not in r.text, r.text
    finally:
        os.unlink(filler)


def test_the_minimums_are_the_evaluations_that_give_the_search_three_generations(client):
    r = client.get("/api/tuning/minimums")
    assert r.status_code == 200, r.text
    assert r.json() == {"generations": 3, "evaluations": {"neurimp": 37, "viscimp": 31, "neurimp+humrac": 37,
                                                          "viscimp+humrac": 31}}
    client.post("/api/auth/logout")
    assert client.get("/api/tuning/minimums").status_code == 401
