"""Suggested-gains jobs in the store: one running at a time, an ended job never changes, interrupted at
start-up, uses append-only; migration 6 keeps an older file's data."""

from __future__ import annotations

import sqlite3

import pytest

from sessions.clinic import Clinic, Conflict, NotFound
from sessions.models import SessionIn, SubjectIn
from sessions.protocol import builtin_protocols, make_plan
from sessions.store import MIGRATIONS, Store
from sessions.tuning import TuningJobs, proposal_differences

SUBJ = SubjectIn(code="S01", height_m=1.78, mass_kg=85, prosthetic_side="right", amputation_level="transfemoral")


def _session(store: Store) -> int:
    r = Clinic(store)
    subj = r.add_subject(SUBJ, "anna")
    plan = make_plan(builtin_protocols()["pagel2017"])
    return r.add_session(SessionIn(subject_id=subj.id), plan.model_dump(mode="json"), "anna", "sim").id


@pytest.fixture
def jobs():
    s = Store(":memory:")
    j = TuningJobs(s)
    j.sid = _session(s)
    return j


def test_one_job_runs_at_a_time_and_the_conflict_names_it(jobs):
    a = jobs.add(jobs.sid, 1, "neurimp", {"evaluations": 2}, "anna")
    assert a.state == "running" and jobs.running() == a
    assert a.options == {"evaluations": 2, "study_name": f"job-{a.id}-{int(a.created_at)}"}
    with pytest.raises(Conflict, match=f"tuning job {a.id} is running"):
        jobs.add(jobs.sid, 1, "viscimp", {}, "anna")
    assert jobs.finish(a.id, "done", {"proposal": {"state1": {"k_i": 2.0}}})
    b = jobs.add(jobs.sid, 1, "viscimp", {}, "anna")
    assert [j.id for j in jobs.jobs(jobs.sid)] == [b.id, a.id]
    assert jobs.job(a.id).proposal == {"state1": {"k_i": 2.0}}


def test_an_ended_job_keeps_its_end_and_progress_stops(jobs):
    a = jobs.add(jobs.sid, 1, "neurimp", {}, "anna")
    jobs.progress(a.id, "searching", 4, 10, 3.5)
    assert (jobs.job(a.id).done, jobs.job(a.id).best_cost) == (4, 3.5)
    assert jobs.finish(a.id, "cancelled")
    assert not jobs.finish(a.id, "done", {"proposal": {}})      # a late child cannot overwrite it
    jobs.progress(a.id, "searching", 9, 10, 1.0)
    j = jobs.job(a.id)
    assert j.state == "cancelled" and j.result is None and j.done == 4
    with pytest.raises(Conflict, match="only a running job"):
        jobs.request_cancel(a.id, "anna")
    with pytest.raises(ValueError, match="state must be one of"):
        jobs.finish(a.id, "running")
    with pytest.raises(NotFound):
        jobs.job(999)


def test_running_jobs_are_interrupted_at_start_up(jobs):
    a = jobs.add(jobs.sid, 1, "neurimp", {}, "anna")
    assert jobs.interrupt_running() == [a.id]
    j = jobs.job(a.id)
    assert j.state == "interrupted" and "start it again" in j.error and j.ended_at is not None
    assert jobs.interrupt_running() == []


def test_uses_are_append_only_and_listed_per_session(jobs):
    a = jobs.add(jobs.sid, 1, "neurimp", {}, "anna")
    jobs.finish(a.id, "done", {"proposal": {"state1": {"k_i": 2.0}}})
    entry = jobs.store.audit("anna", "gains", {"version": 1}, {"version": 2}, applied=True)
    use = jobs.add_use(a.id, entry.id, "anna", 2)
    [(job, got)] = jobs.uses(jobs.sid)
    assert job.id == a.id and got == use and got.schedule_version == 2
    with pytest.raises(sqlite3.IntegrityError, match="clinical record"):
        jobs._db.execute("DELETE FROM tuning_uses")
    with pytest.raises(sqlite3.IntegrityError, match="clinical record"):
        jobs._db.execute("UPDATE tuning_uses SET schedule_version = 9")
    assert jobs.uses(jobs.sid + 1) == []


def test_a_schema_5_file_migrates_and_keeps_its_data(tmp_path):
    path = tmp_path / "k.sqlite3"
    db = sqlite3.connect(path)
    db.executescript("BEGIN;\n" + "\n".join(MIGRATIONS[:5]) + "\nPRAGMA user_version = 5;\nCOMMIT;")
    db.execute("INSERT INTO audit (at, user_name, action, old, new, applied) "
               "VALUES (1.0, 'anna', 'gains', '1', '2', 1)")
    db.commit()
    db.close()
    s = Store(path)
    assert s.schema_version() == len(MIGRATIONS) == 8
    assert [e.action for e in s.audit_entries()] == ["gains"]
    assert TuningJobs(s).jobs() == []


def test_a_schema_6_file_keeps_its_uses_as_applied_as_proposed(tmp_path):
    path = tmp_path / "k.sqlite3"
    db = sqlite3.connect(path)
    db.executescript("BEGIN;\n" + "\n".join(MIGRATIONS[:6]) + "\nPRAGMA user_version = 6;\nCOMMIT;")
    db.close()
    s = Store(path)
    sid = _session(s)
    jobs = TuningJobs(s)
    job = jobs.add(sid, 1, "neurimp", {}, "anna")
    jobs.finish(job.id, "done", {"proposal": {"state1": {"k_i": 2.0}}})
    entry = s.audit("anna", "gains", None, None, applied=True).id
    use = jobs.add_use(job.id, entry, "anna", 2)
    assert use.differs == {} and jobs.uses_of(job.id)[0].differs == {}
    changed = jobs.add_use(job.id, entry, "anna", 3, {"state1.k_i": {"proposed": 2.0, "applied": 2.2}})
    assert jobs.uses_of(job.id)[1] == changed and changed.differs["state1.k_i"]["applied"] == 2.2


def test_proposal_differences_name_each_field_set_otherwise():
    before = {"state1": {"K": 1.0, "k_i": 1.0}, "state2": {"K": 2.0}}
    proposal = {"state1": {"k_i": 1.5}}
    assert proposal_differences(proposal, before, {"state1": {"K": 1.0, "k_i": 1.5}, "state2": {"K": 2.0}}) == {}
    rounding = {"state1": {"K": 1.0, "k_i": 1.5 + 1e-12}, "state2": {"K": 2.0}}
    assert proposal_differences(proposal, before, rounding) == {}
    assert proposal_differences(proposal, before, {"state1": {"K": 1.2, "k_i": 1.6}, "state2": {"K": 2.0}}) == {
        "state1.K": {"proposed": None, "applied": 1.2}, "state1.k_i": {"proposed": 1.5, "applied": 1.6}}


def test_a_schema_7_file_keeps_its_sessions_with_their_start_mode_unknown(tmp_path):
    from sessions.clinic import Clinic

    path = tmp_path / "k.sqlite3"
    db = sqlite3.connect(path)
    db.executescript("BEGIN;\n" + "\n".join(MIGRATIONS[:7]) + "\nPRAGMA user_version = 7;\nCOMMIT;")
    db.execute("INSERT INTO subjects (code, height_m, mass_kg, prosthetic_side, amputation_level, created_at, "
               "created_by) VALUES ('S01', 1.8, 80, 'right', 'transfemoral', 1.0, 'anna')")
    plan = make_plan(builtin_protocols()["pagel2017"]).model_dump_json()
    db.execute("INSERT INTO sessions (subject_id, started_at, therapist, plant, plan) "
               "VALUES (1, 2.0, 'anna', 'sim', ?)", (plan,))
    db.commit()
    db.close()
    s = Store(path)
    sess = Clinic(s).session(1)
    assert s.schema_version() == 8 and (sess.start_impedance, sess.start_humrac) == (None, None)
