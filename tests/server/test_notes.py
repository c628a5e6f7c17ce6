"""Subject and session notes: stored (with a migration for older files), edited through the API, audited,
length-limited, and free text with NUL or bidi control characters refused with nothing changed."""

from __future__ import annotations

import sqlite3

import pytest

from sessions.store import MIGRATIONS, Store
from tests.support.clinical import QUICK_PROTOCOL, SUBJECT, make_client, write_protocol
from tests.support.fakes import login


@pytest.fixture
def client(tmp_path):
    write_protocol(tmp_path, QUICK_PROTOCOL)
    c, _ctl = make_client(tmp_path)
    sid = c.post("/api/subjects", json=SUBJECT).json()["id"]
    c.subject_id = sid
    c.session_id = c.post("/api/sessions", json={"subject_id": sid, "protocol_id": "quick"}).json()["id"]
    return c


def _notes_audit(client, action):
    return [e for e in client.get("/api/audit", params={"limit": 100}).json() if e["action"] == action]


def test_session_and_subject_notes_round_trip_and_are_audited(client):
    text = "Socket refitted.\nKnee feels «stiff» at heel strike; 5° more flexion wanted — Zürich."
    r = client.put(f"/api/sessions/{client.session_id}/notes", json={"text": text, "reason": "after trial 2"})
    assert r.status_code == 200, r.text
    assert r.json()["notes"] == text and r.json()["notes_updated_by"] == "therapist"
    state = client.get(f"/api/sessions/{client.session_id}").json()
    assert state["session"]["notes"] == text and state["session"]["notes_updated_at"] > 0
    r = client.put(f"/api/subjects/{client.subject_id}/notes", json={"text": "uses a cane outdoors"})
    assert r.status_code == 200 and client.get(f"/api/subjects/{client.subject_id}").json()["notes"] == \
        "uses a cane outdoors"
    [e] = _notes_audit(client, "session.notes")
    assert e["old"] == "" and e["new"] == text and e["reason"] == "after trial 2" and e["user"] == "therapist"
    [e] = _notes_audit(client, "subject.notes")
    assert e["old"] == SUBJECT["notes"] and e["new"] == "uses a cane outdoors"
    r = client.post(f"/api/sessions/{client.session_id}/close", json={"reason": "the patient is tired"})
    assert r.status_code == 200
    assert client.put(f"/api/sessions/{client.session_id}/notes", json={"text": "seen by Dr B"}).status_code == 200


@pytest.mark.parametrize("bad, why", [("left\x00right", "U+0000"), ("dose \u202e01\u202c", "U+202E"),
                                      ("a\u2066b\u2069", "U+2066"), ("bell\x07", "U+0007"),
                                      ("x" * 2001, "at most 2000")])
def test_bad_notes_are_refused_saying_why_and_nothing_changes(client, bad, why):
    for url in (f"/api/sessions/{client.session_id}/notes", f"/api/subjects/{client.subject_id}/notes"):
        r = client.put(url, json={"text": bad})
        assert r.status_code == 422, r.text
        assert why in r.text and "text" in r.text
    assert client.get(f"/api/sessions/{client.session_id}").json()["session"]["notes"] == ""
    assert client.get(f"/api/subjects/{client.subject_id}").json()["notes"] == SUBJECT["notes"]
    assert _notes_audit(client, "session.notes") == [] and _notes_audit(client, "subject.notes") == []
    # the same rule where notes are first entered
    r = client.post("/api/sessions", json={"subject_id": client.subject_id, "protocol_id": "quick", "notes": bad})
    assert r.status_code == 422


def test_only_therapists_edit_notes_and_unknown_ids_are_404(client):
    assert client.put("/api/sessions/999/notes", json={"text": "x"}).status_code == 404
    assert client.put("/api/subjects/999/notes", json={"text": "x"}).status_code == 404
    assert client.put(f"/api/sessions/{client.session_id}/notes", json={"txt": "x"}).status_code == 422
    login(client, "viewer")
    assert client.put(f"/api/sessions/{client.session_id}/notes", json={"text": "x"}).status_code == 403
    assert client.put(f"/api/subjects/{client.subject_id}/notes", json={"text": "x"}).status_code == 403


def test_a_schema_2_file_with_notes_migrates_and_keeps_them(tmp_path):
    path = tmp_path / "k.sqlite3"
    db = sqlite3.connect(path)
    db.executescript(f"BEGIN;\n{MIGRATIONS[0]}\n{MIGRATIONS[1]}\nPRAGMA user_version = 2;\nCOMMIT;")
    db.execute("INSERT INTO subjects (code, height_m, mass_kg, prosthetic_side, amputation_level, notes, created_at, "
               "created_by) VALUES ('S09', 1.7, 70, 'left', 'transfemoral', 'old note', 1.0, 'anna')")
    db.commit()
    db.close()
    from sessions.clinic import Clinic

    r = Clinic(Store(path))
    assert r.store.schema_version() == len(MIGRATIONS) >= 3
    s = r.subject(1)
    assert s.notes == "old note" and s.notes_updated_at is None and s.notes_updated_by == ""
    s = r.set_subject_notes(1, "new note", "bert")
    assert s.notes == "new note" and s.notes_updated_by == "bert"
