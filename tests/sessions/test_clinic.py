"""Clinical tables: migration from an empty file and from schema 1, constraints, append-only rows."""

from __future__ import annotations

import sqlite3

import pytest

from server.accounts import Accounts
from sessions.clinic import Clinic, Conflict, NotFound
from sessions.models import SessionIn, SubjectIn
from sessions.protocol import builtin_protocols, make_plan
from sessions.store import MIGRATIONS, Store

TABLES = {"subjects", "sessions", "trials", "questionnaire_responses", "safety_events"}
SUBJ = SubjectIn(code="S01", height_m=1.78, mass_kg=85, prosthetic_side="right",
                 amputation_level="knee disarticulation")


def _tables(db) -> set[str]:
    return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def test_empty_file_migrates_to_the_latest_schema(tmp_path):
    s = Store(tmp_path / "k.sqlite3")
    assert s.schema_version() == len(MIGRATIONS) >= 2
    assert TABLES | {"users", "audit"} <= _tables(s._db)


def test_schema_1_file_with_data_migrates_and_keeps_it(tmp_path):
    path = tmp_path / "k.sqlite3"
    db = sqlite3.connect(path)
    db.executescript(f"BEGIN;\n{MIGRATIONS[0]}\nPRAGMA user_version = 1;\nCOMMIT;")
    db.execute("INSERT INTO users (name, role, password_hash, created_at) VALUES ('anna', 'admin', 'h', 1.0)")
    db.execute("INSERT INTO audit (at, user_name, action, old, new, applied) "
               "VALUES (1.0, 'anna', 'gains', '1', '2', 1)")
    db.commit()
    db.close()
    s = Store(path)
    assert s.schema_version() == len(MIGRATIONS)
    assert _tables(s._db) >= TABLES
    assert [u.name for u in Accounts(s).users()] == ["anna"]
    assert [e.action for e in s.audit_entries()] == ["gains"]
    r = Clinic(s)
    subj = r.add_subject(SUBJ, "anna")
    assert r.subject(subj.id).code == "S01"


def _session(r: Clinic):
    subj = r.add_subject(SUBJ, "anna")
    plan = make_plan(builtin_protocols()["pagel2017"])
    return r.add_session(SessionIn(subject_id=subj.id), plan.model_dump(mode="json"), "anna", "sim")


def test_clinic_constraints_and_append_only_clinical_data():
    s = Store(":memory:")
    r = Clinic(s)
    sess = _session(r)
    with pytest.raises(Conflict, match="in use"):
        r.add_subject(SUBJ.model_copy(update={"code": "s01"}), "anna")
    with pytest.raises(NotFound):
        r.session(99)
    t = r.add_trial(sess.id, 0, "F", 0, "viscimp", "viscimp", False, 0.75, {"schedule": {"version": 1}}, "anna")
    assert t.recording == f"recordings/trial-{t.id:06d}.ktrec" and t.status == "running"
    with pytest.raises(Conflict, match="running"):
        r.add_trial(sess.id, 1, "F", 0, "neurimp", "neurimp", False, 0.75, {"schedule": {"version": 1}}, "anna")
    r.end_trial(t.id, "done", "anna")
    with pytest.raises(Conflict, match="not running"):
        r.end_trial(t.id, "done", "anna")
    resp = r.add_response(sess.id, 4, "1", "pagel2017-table5", 1, "viscimp", "neurimp", ["viscimp", "neurimp"],
                          {"A1": 3}, "anna")
    ev = r.add_safety_event(sess.id, t.id, "estop", "pressed")
    for sql in ("DELETE FROM trials", f"UPDATE questionnaire_responses SET answers = '{{}}' WHERE id = {resp.id}",
                "DELETE FROM questionnaire_responses", f"UPDATE safety_events SET kind = 'x' WHERE id = {ev.id}",
                "DELETE FROM safety_events"):
        with pytest.raises(sqlite3.IntegrityError):
            s._db.execute(sql)
    with pytest.raises(sqlite3.IntegrityError):   # foreign keys on: no session without its subject
        s._db.execute("INSERT INTO sessions (subject_id, started_at, therapist, plant, plan) "
                      "VALUES (999, 1, 'x', 'sim', '{}')")
    assert [e.action for e in r.audit_for_session(sess.id)] == [
        "session.create", "trial.start", "trial.stop", "questionnaire.response"]


def test_subject_correction_is_audited_old_to_new():
    s = Store(":memory:")
    r = Clinic(s)
    subj = r.add_subject(SUBJ, "anna")
    r.update_subject(subj.id, SUBJ.model_copy(update={"mass_kg": 80.0}), "anna", reason="weighed again")
    e = s.audit_entries(action="subject.update")[0]
    assert e.old["mass_kg"] == 85 and e.new["mass_kg"] == 80 and e.reason == "weighed again"
    assert r.subject(subj.id).mass_kg == 80


def test_a_reused_trial_id_never_appends_to_an_old_recording(tmp_path):
    r = Clinic(Store(tmp_path / "kneetune.sqlite3"))
    sess = _session(r)
    old = tmp_path / "recordings" / "trial-000001.ktrec"
    old.parent.mkdir()
    old.write_bytes(b"KTREC001 from a store that was made anew")
    t = r.add_trial(sess.id, 0, "F", 0, "viscimp", "viscimp", False, 0.75, {"schedule": {"version": 1}}, "anna")
    assert t.id == 1 and not old.exists()
    kept = list(old.parent.glob("trial-000001.ktrec.set-aside-*"))
    assert len(kept) == 1 and kept[0].read_bytes().endswith(b"made anew")
