"""Clinical API over a real SQLite file: subjects, sessions, trials with mode switches, questionnaires, reports."""

from __future__ import annotations

import time

import pytest

from sessions.recording import recording_path
from sessions.simulate import write_simulated_trial
from tests.support.clinical import QUICK_PROTOCOL, SUBJECT, make_client, write_protocol
from tests.support.fakes import login


@pytest.fixture
def client(tmp_path):
    write_protocol(tmp_path, QUICK_PROTOCOL)
    c, ctl = make_client(tmp_path)
    c.ctl = ctl
    c.data_dir = tmp_path
    return c


def _problem_fields(r) -> list[str]:
    return [p["field"] for p in r.json()["detail"]["problems"]]


def test_subjects_validation_roles_and_unique_codes(client):
    r = client.post("/api/subjects", json={**SUBJECT, "code": "Anna Muster"})
    assert r.status_code == 422 and _problem_fields(r) == ["code"]
    r = client.post("/api/subjects", json={**SUBJECT, "height_m": 3.1})
    assert r.status_code == 422 and _problem_fields(r) == ["height_m"]
    r = client.post("/api/subjects", json=SUBJECT)
    assert r.status_code == 201 and r.json()["code"] == "S01"
    assert client.post("/api/subjects", json={**SUBJECT, "code": "s01"}).status_code == 409
    login(client, "viewer")
    assert client.get("/api/subjects").json()[0]["code"] == "S01"
    assert client.post("/api/subjects", json={**SUBJECT, "code": "S02"}).status_code == 403
    assert client.get("/api/subjects/999").status_code == 404


def test_unknown_protocol_is_a_422_naming_it(client):
    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    r = client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "nope"})
    assert r.status_code == 422 and _problem_fields(r) == ["protocol_id"]
    assert {p["id"] for p in client.get("/api/protocols").json()} >= {"pagel2017", "pagel2017-short", "quick"}


def _session(client, **kw) -> dict:
    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    r = client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "quick", **kw})
    assert r.status_code == 201, r.text
    return client.get(f"/api/sessions/{r.json()['id']}").json()


def _walk(client, sess_id: int, step_index: int, mode: str, seconds: float = 0.0) -> int:
    r = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": step_index})
    assert r.status_code == 201, r.text
    tid = r.json()["id"]
    if seconds:   # stand in for the recorder process
        write_simulated_trial(recording_path(client.data_dir, tid), mode, seconds, trial_id=tid)
    r = client.post(f"/api/trials/{tid}/stop", json={})
    assert r.status_code == 200, r.text
    return tid


def test_trial_switches_the_mode_snapshots_the_config_and_marks_the_ring(client):
    s = _session(client)
    sess_id = s["session"]["id"]
    steps = s["session"]["plan"]["steps"]
    assert [st["mode"] for st in steps if st["kind"] == "walk"] == [
        "neurimp", "viscimp", "neurimp", "neurimp", "neurimp+humrac", "viscimp", "viscimp+humrac"]
    assert s["progress"]["current"] == 0
    # not due yet
    r = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 1})
    assert r.status_code == 409 and "step 1 comes first" in r.json()["detail"]
    _walk(client, sess_id, 0, "neurimp")
    r = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 1})
    assert r.status_code == 201
    t = r.json()
    assert t["control_mode"] == "viscimp" and t["impedance"] == "viscimp" and not t["humrac"]
    assert t["schedule"]["impedance"] == "viscimp" and t["status"] == "running"
    assert client.ctl.loop.trial_id == t["id"]          # the controller tags records with it
    assert client.ctl.loop.config.schedule.impedance == "viscimp"
    assert client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 1}).status_code == 409
    r = client.get(f"/api/sessions/{sess_id}").json()
    assert r["timer"]["trial_id"] == t["id"] and r["progress"]["running_trial"] == t["id"]
    r = client.post(f"/api/trials/{t['id']}/stop", json={})
    assert r.status_code == 200 and r.json()["trial"]["status"] == "done"
    assert client.ctl.loop.trial_id == 0
    assert r.json()["recording_complete"] is False   # no recorder in this test: said so, not hidden
    ops = [c["op"] for c in client.ctl.sent]
    assert ops[-3:] == ["set_impedance", "trial_start", "trial_stop"]
    audit = [e["action"] for e in client.get("/api/audit?limit=50").json()]
    assert {"impedance", "trial.start", "trial.stop", "session.create", "subject.create"} <= set(audit)


def test_questionnaire_validation_names_the_item(client):
    s = _session(client)
    sess_id = s["session"]["id"]
    q1 = next(st["index"] for st in s["session"]["plan"]["steps"] if st["kind"] == "questionnaire")
    r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": q1, "answers": {}})
    assert r.status_code == 409 and "not walked yet" in r.json()["detail"]
    for i in range(q1):
        _walk(client, sess_id, i, "x")
    good = {"A1": 4, "A2": 3, "C": 4, "D": "second"}
    cases = [({k: v for k, v in good.items() if k != "A1"}, "answers.A1"),
             ({**good, "C": 6}, "answers.C"),
             ({**good, "C": 2.5}, "answers.C"),
             ({**good, "D": "both"}, "answers.D"),
             ({**good, "B": 2}, "answers.B"),          # condition 1 has no HuMRAC: B does not apply
             ({**good, "Z": 1}, "answers.Z")]
    for answers, field in cases:
        r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": q1, "answers": answers})
        assert r.status_code == 422, (answers, r.text)
        assert _problem_fields(r) == [field], r.json()
    r = client.post(f"/api/sessions/{sess_id}/responses", headers={"Content-Type": "application/json"},
                    content=f'{{"step_index": {q1}, "answers": {{"A1": NaN, "A2": 3, "C": 4, "D": "none"}}}}')
    assert r.status_code == 422 and _problem_fields(r) == ["answers.A1"], r.text
    r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": 0, "answers": good})
    assert r.status_code == 422 and _problem_fields(r) == ["step_index"]
    r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": q1, "answers": {**good, "A2": None}})
    assert r.status_code == 201, r.text
    resp = r.json()
    assert resp["instrument_id"] == "pagel2017-table5" and resp["instrument_version"] == 1
    assert (resp["mode_1"], resp["mode_2"], resp["presented"]) == ("viscimp", "neurimp", ["viscimp", "neurimp"])
    # a correction supersedes, the first stays in the record
    r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": q1, "answers": good})
    assert r.status_code == 201 and r.json()["supersedes"] == resp["id"]
    assert len(client.get(f"/api/sessions/{sess_id}").json()["responses"]) == 1


def test_blinded_randomised_form_names_no_mode_and_the_order_is_recorded(client):
    s = _session(client, randomise=True, blinded=True, seed=11)
    plan = s["session"]["plan"]
    assert plan["randomised"] and plan["blinded"] and plan["seed"] == 11
    q = [st for st in plan["steps"] if st["kind"] == "questionnaire"]
    assert sorted(plan["condition_order"]) == ["1", "2", "3"]
    form = client.get(f"/api/sessions/{s['session']['id']}/questionnaire/{q[0]['index']}").json()
    text = " ".join(i["text"] for i in form["items"])
    text += " ".join(c["label"] for i in form["items"] for c in i["choices"])
    assert "the first mode" in text and "the second mode" in text
    assert "ViscImp" not in text and "NeurImp" not in text and "HuMRAC" not in text.replace("adaptive", "")
    for st in q:
        assert set(st["presented"]) == {st["mode_1"], st["mode_2"]}
    # in German, for a German-speaking patient: every text, the blinded names a word that keeps its form
    de = client.get(f"/api/sessions/{s['session']['id']}/questionnaire/{q[0]['index']}", params={"lang": "de"}).json()
    assert de["instrument"]["title"].startswith("Pagel et al. 2017, Fragen")
    question = "Wie schwierig ist der Übergang vom Stand in den Schwung?"
    assert [i["text"] for i in de["items"]][:2] == [f"{question} (Variante 1)", f"{question} (Variante 2)"]
    assert de["items"][0]["anchors"] == {"1": "zu leicht", "5": "zu schwierig"}
    assert [c["label"] for c in de["items"][-1]["choices"]] == ["Variante 1", "Variante 2", "keine Vorliebe"]
    assert client.get(f"/api/sessions/{s['session']['id']}/questionnaire/{q[0]['index']}",
                      params={"lang": "fr"}).status_code == 422


def test_full_session_report_and_archive(client):
    s = _session(client)
    sess_id = s["session"]["id"]
    for st in s["session"]["plan"]["steps"]:
        if st["kind"] == "walk":
            _walk(client, sess_id, st["index"], st["mode"], seconds=6.0 if st["slot"] else 0.0)
        else:
            answers = {"A1": 3, "A2": 2, "C": 4, "D": "second"}
            if "humrac" in st["mode_2"]:
                answers["B"] = 1
            r = client.post(f"/api/sessions/{sess_id}/responses", json={"step_index": st["index"], "answers": answers})
            assert r.status_code == 201, r.text
    state = client.get(f"/api/sessions/{sess_id}").json()
    assert state["progress"]["complete"] and state["current_step"] is None
    r = client.post(f"/api/sessions/{sess_id}/report", json={})
    assert r.status_code == 202
    job = r.json()
    seen = set()
    deadline = time.monotonic() + 60
    while job["state"] == "running" and time.monotonic() < deadline:
        seen.add(job["progress"])
        time.sleep(0.05)
        job = client.get(f"/api/reports/{job['id']}").json()
    assert job["state"] == "done", job
    html = client.get(f"/api/reports/{job['id']}/report.html").text
    assert "Table IV analogue" in html and "Table V analogue" in html and "<svg" in html
    pdf = client.get(f"/api/reports/{job['id']}/report.pdf").content
    assert pdf.startswith(b"%PDF")
    z = client.get(f"/api/sessions/{sess_id}/archive.zip")
    assert z.status_code == 200 and z.content[:2] == b"PK"
    tid = state["trials"][1]["id"]
    assert client.get(f"/api/trials/{tid}/export.csv").text.startswith("# units")
    assert client.get(f"/api/trials/{tid}/export.c3d").status_code == 200
    login(client, "viewer")
    assert client.get(f"/api/sessions/{sess_id}/archive.zip").status_code == 403
    assert client.post(f"/api/sessions/{sess_id}/report", json={}).status_code == 403


def test_a_fall_in_a_trial_is_stored_as_a_timed_safety_event(client):
    """On a trial's stop, each fall of the simulated patient in its recording becomes a safety event "fall"
    at its time (the session's safety list and the report read it)."""
    from sessions.recording import RecordingWriter, read_recording

    s = _session(client)
    st = next(x for x in s["session"]["plan"]["steps"] if x["kind"] == "walk")
    r = client.post(f"/api/sessions/{s['session']['id']}/trials", json={"step_index": st["index"]})
    tid = r.json()["id"]
    path = recording_path(client.data_dir, tid)
    write_simulated_trial(path, st["mode"], 3.0, trial_id=tid)
    recs = read_recording(path).records.copy()
    recs["contacts"] = 1
    recs["fallen"] = 0
    recs["fallen"][1200:1900] = 1                      # one fall, 1.2 s into the walk
    path.unlink()
    w = RecordingWriter(path, tid, {"label": "with a fall"})
    w.append(recs)
    w.end()
    assert client.post(f"/api/trials/{tid}/stop", json={}).status_code == 200
    trial = next(t for t in client.get(f"/api/sessions/{s['session']['id']}").json()["trials"] if t["id"] == tid)
    from sessions.clinic import Clinic

    falls = [e for e in Clinic(client.app.state.store).safety_events(s["session"]["id"]) if e.kind == "fall"]
    assert len(falls) == 1 and falls[0].trial_id == tid and "1.2 s into the trial" in falls[0].detail
    assert falls[0].at == pytest.approx(trial["started_at"] + 1.2, abs=0.01)


def test_a_session_stores_which_plant_ran(tmp_path):
    """The session keeps the plant's detail the supervisor passes (the virtual patient's body, a hardware profile)."""
    from server.supervisor import Supervisor

    sup = Supervisor("sim", None, "127.0.0.1", 0, 0, tmp_path, subject="S2")
    assert sup.plant_detail() == "patient:S2"
    assert Supervisor("sim", None, "127.0.0.1", 0, 0, tmp_path, sim_plant="replay").plant_detail() == "replay"
    hw = Supervisor("hardware", "/etc/kneetune/ANGELAA left.json", "127.0.0.1", 0, 0, tmp_path)
    assert hw.plant_detail() == "profile:ANGELAA_left"
    write_protocol(tmp_path, QUICK_PROTOCOL)
    c, _ = make_client(tmp_path)
    c.app.state.settings = c.app.state.settings.model_copy(update={"plant_detail": sup.plant_detail()})
    s = _session(c)
    assert s["session"]["plant"] == "sim:patient:S2"


def test_a_session_ends_early_with_a_reason_and_the_steps_left_are_reported_not_done(client):
    s = _session(client)
    sid = s["session"]["id"]
    first = s["session"]["plan"]["steps"][0]
    _walk(client, sid, first["index"], first["mode"], seconds=4.0)
    n_steps = len(s["session"]["plan"]["steps"])
    left = ", ".join(str(i) for i in range(2, n_steps + 1))
    r = client.post(f"/api/sessions/{sid}/close", json={})
    assert r.status_code == 422 and f"steps {left} are not done" in r.json()["detail"]["message"], r.text
    assert r.json()["detail"]["problems"][0]["field"] == "reason"        # the form every 422 has
    assert client.get(f"/api/sessions/{sid}").json()["session"]["closed_at"] is None   # nothing changed
    r = client.post(f"/api/sessions/{sid}/close", json={"reason": "the patient is tired"})
    assert r.status_code == 200 and r.json()["closed_at"] is not None
    entry = client.get("/api/audit", params={"action": "session.close"}).json()[0]
    assert entry["reason"] == "the patient is tired" and f"steps not done: {left}" in entry["detail"]
    from sessions.clinic import Clinic
    from sessions.report import build_report
    from sessions.report_html import render_html

    html = render_html(build_report(Clinic(client.app.state.store), sid, client.data_dir))
    assert f"the patient is tired; steps {left} not done" in html and "Ended early" in html


def test_closing_returns_to_the_mode_the_session_started_with_only_when_asked(client):
    client.put("/api/mode", json={"impedance": "viscimp", "humrac": False, "reason": "start"})
    s = _session(client)
    sid = s["session"]["id"]
    assert (s["session"]["start_impedance"], s["session"]["start_humrac"]) == ("viscimp", False)
    steps = s["session"]["plan"]["steps"]
    _walk(client, sid, 0, steps[0]["mode"])                           # neurimp
    assert client.get("/api/mode").json()["impedance"] == "neurimp"
    r = client.post(f"/api/sessions/{sid}/close", json={"reason": "tired", "return_to_start_mode": True})
    assert r.status_code == 200 and r.json()["closed_at"] is not None, r.text
    assert client.get("/api/mode").json()["impedance"] == "viscimp"
    entry = client.get("/api/audit", params={"action": "impedance"}).json()[0]
    assert (entry["old"], entry["new"]) == ("neurimp", "viscimp")
    assert entry["reason"] == f"session {sid} closed: back to the mode it started with"
    # without asking, the last condition's mode stays
    sid2 = client.post("/api/sessions", json={"subject_id": s["session"]["subject_id"],
                                              "protocol_id": "quick"}).json()["id"]
    _walk(client, sid2, 0, "neurimp")
    assert client.post(f"/api/sessions/{sid2}/close", json={"reason": "tired"}).status_code == 200
    assert client.get("/api/mode").json()["impedance"] == "neurimp"


def test_returning_to_an_unrecorded_start_mode_is_refused_and_leaves_the_session_open(client):
    from sessions.clinic import Clinic
    from sessions.models import SessionIn
    from sessions.protocol import load_protocols, make_plan

    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    plan = make_plan(load_protocols(client.data_dir)["quick"], False, False, 0)
    sess = Clinic(client.app.state.store).add_session(SessionIn(subject_id=sid, protocol_id="quick"),
                                                      plan.model_dump(mode="json"), "therapist", "sim")
    assert sess.start_impedance is None                              # a session from before the mode was kept
    r = client.post(f"/api/sessions/{sess.id}/close", json={"reason": "tired", "return_to_start_mode": True})
    assert r.status_code == 409 and "was not recorded" in r.json()["detail"]
    assert client.get(f"/api/sessions/{sess.id}").json()["session"]["closed_at"] is None
    assert client.post(f"/api/sessions/{sess.id}/close", json={"reason": "tired", "bogus": 1}).status_code == 422


def test_a_refused_trial_start_is_recorded_as_aborted(client):
    s = _session(client)
    client.ctl.loop.trial_id = 99   # the controller runs a trial nobody here started
    r = client.post(f"/api/sessions/{s['session']['id']}/trials", json={"step_index": 0})
    assert r.status_code == 409 and "refused" in r.json()["detail"]
    t = client.get(f"/api/sessions/{s['session']['id']}").json()["trials"]
    assert [x["status"] for x in t] == ["aborted"]


def test_no_trial_starts_while_the_estop_is_latched(client):
    s = _session(client)
    client.ctl.loop.handle({"op": "estop"})
    r = client.post(f"/api/sessions/{s['session']['id']}/trials", json={"step_index": 0})
    assert r.status_code == 409 and "e-stop is latched" in r.json()["detail"]
    assert client.get(f"/api/sessions/{s['session']['id']}").json()["trials"] == []
    client.ctl.loop.handle({"op": "reset_estop"})
    assert client.post(f"/api/sessions/{s['session']['id']}/trials", json={"step_index": 0}).status_code == 201


def test_a_protocol_naming_a_missing_questionnaire_is_refused(client):
    write_protocol(client.data_dir, {**QUICK_PROTOCOL, "id": "noq", "instrument": "does-not-exist"})
    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    r = client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "noq"})
    assert r.status_code == 422 and "does-not-exist" in r.json()["detail"]["problems"][0]["message"]


def test_short_and_damaged_recordings_are_clear_4xx_or_skipped_never_500(client):
    s = _session(client)
    sess_id = s["session"]["id"]
    short = _walk(client, sess_id, 0, "neurimp", seconds=0.005)
    assert client.get(f"/api/trials/{short}/export.csv").status_code == 200
    r = client.get(f"/api/trials/{short}/export.c3d")
    assert r.status_code == 409 and "C3D frame" in r.json()["detail"]
    damaged = _walk(client, sess_id, 1, "viscimp")
    path = recording_path(client.data_dir, damaged)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"KTREC001\xff\xff\xff\xff")
    r = client.get(f"/api/trials/{damaged}/export.csv")
    assert r.status_code == 409 and "header" in r.json()["detail"]
    assert client.get(f"/api/sessions/{sess_id}/archive.zip").status_code == 200
    job = client.post(f"/api/sessions/{sess_id}/report", json={}).json()
    deadline = time.monotonic() + 60
    while job["state"] == "running" and time.monotonic() < deadline:
        time.sleep(0.05)
        job = client.get(f"/api/reports/{job['id']}").json()
    assert job["state"] == "done", job
    html = client.get(f"/api/reports/{job['id']}/report.html").text
    assert "header is cut short" in html


def test_an_estop_and_gain_changes_mark_the_running_trial_and_leave_its_step_due(client):
    s = _session(client)
    sess_id = s["session"]["id"]
    tid = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 0}).json()["id"]
    r = client.put("/api/gains", headers={"If-Match": str(client.get("/api/gains").json()["version"])},
                   json={"schedule": {"state2": {"K": 2.2}}, "reason": "during the walk"})
    assert r.status_code == 200, r.text
    assert client.put("/api/mode", json={"humrac": True, "reason": "try it"}).status_code == 200
    login(client, "viewer")                       # anyone watching may stop the knee
    r = client.post("/api/estop")
    assert r.status_code == 200 and r.json() == {"estop": True, "by": "viewer", "trial_id": tid}
    assert client.post("/api/estop/reset").status_code == 403
    assert client.post(f"/api/trials/{tid}/accept", json={"reason": "x"}).status_code == 403
    entry = client.get("/api/audit", params={"action": "estop"}).json()[0]
    assert entry["user"] == "viewer" and entry["applied"]
    login(client, "therapist")
    running = client.get(f"/api/trials/{tid}").json()["trial"]
    assert running["marks"] == {"estop": True, "gain_changes": 2}
    assert client.post(f"/api/trials/{tid}/accept", json={"reason": "x"}).status_code == 409   # still running
    assert client.post(f"/api/trials/{tid}/stop", json={}).status_code == 200
    state = client.get(f"/api/sessions/{sess_id}").json()
    assert state["progress"]["current"] == 0          # the e-stopped walk does not count
    assert state["trials"][0]["marks"]["estop"] and state["trials"][0]["accepted_by"] is None
    r = client.post(f"/api/trials/{tid}/accept", json={"reason": "walked long enough before the stop"})
    assert r.status_code == 200 and r.json()["trial"]["accepted_by"] == "therapist"
    assert client.get(f"/api/sessions/{sess_id}").json()["progress"]["current"] == 1
    accept = client.get("/api/audit", params={"action": "trial.accept"}).json()[0]
    assert accept["reason"] == "walked long enough before the stop"
    client.post("/api/estop/reset")


def test_a_short_trial_counts_only_when_accepted(client):
    write_protocol(client.data_dir, {**QUICK_PROTOCOL, "id": "timed", "familiarisation_min_s": 60, "mode_min_s": 60})
    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    sess_id = client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "timed"}).json()["id"]
    tid = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 0}).json()["id"]
    assert client.post(f"/api/trials/{tid}/stop", json={}).status_code == 200
    state = client.get(f"/api/sessions/{sess_id}").json()
    assert state["progress"]["current"] == 0 and state["trials"][0]["marks"] == {"estop": False, "gain_changes": 0}
    tid = client.post(f"/api/sessions/{sess_id}/trials", json={"step_index": 0}).json()["id"]
    r = client.post(f"/api/trials/{tid}/stop", json={"accept": True, "reason": "the subject was tired"})
    assert r.status_code == 200 and r.json()["trial"]["accept_reason"] == "the subject was tired"
    assert client.get(f"/api/sessions/{sess_id}").json()["progress"]["current"] == 1


def test_each_account_keeps_its_language(client):
    assert client.get("/api/auth/me").json()["user"]["language"] == ""   # the browser's until chosen
    r = client.put("/api/auth/me/language", json={"language": "de"})
    assert r.status_code == 200 and r.json()["user"]["language"] == "de"
    assert client.put("/api/auth/me/language", json={"language": "fr"}).status_code == 422
    assert client.get("/api/auth/me").json()["user"]["language"] == "de"
    login(client, "viewer")
    assert client.get("/api/auth/me").json()["user"]["language"] == ""


def test_a_negative_questionnaire_step_is_422(client):
    r = client.get("/api/sessions/1/questionnaire/-1")
    assert r.status_code == 422 and "step_index" in r.text
