"""Audit before apply, over a real SQLite file and the controller's real command handling.

A change is written as ``pending`` before it is sent and then marked with its outcome; when
SQLite refuses the write (here ``PRAGMA query_only``, the same ``OperationalError`` path as a
full disk, which `tests/system/test_disk_full.py` fills for real) nothing is sent and the answer is
503. The e-stop latch alone is sent whatever the store, and its entry is written once it can be.
Trial start and stop stay consistent between the controller and the store in every order.
"""

from __future__ import annotations

import sqlite3

import pytest

from sessions.store import Store
from tests.support.clinical import QUICK_PROTOCOL, SUBJECT, make_client, write_protocol

#: A valid gain change with its reason.
K_35 = {"schedule": {"state1": {"K": 3.5}}, "reason": "test"}


@pytest.fixture
def client(tmp_path):
    write_protocol(tmp_path, QUICK_PROTOCOL)
    c, ctl = make_client(tmp_path)
    c.ctl = ctl
    c.store = c.app.state.store
    return c


def _store_refuses(client, refuse: bool) -> None:
    client.store._db.execute(f"PRAGMA query_only = {'ON' if refuse else 'OFF'}")


def _audit(client) -> list[dict]:
    return client.get("/api/audit?limit=100").json()


def test_a_change_is_pending_before_it_is_sent_and_marked_after(client):
    seen = []
    real_send = client.ctl.send

    def send(command, timeout_s=1.0):
        seen.append([(e["action"], e["status"]) for e in _audit(client)][:1])
        return real_send(command, timeout_s)

    client.ctl.send = send
    v = client.get("/api/gains").json()["version"]
    r = client.put("/api/gains", headers={"If-Match": str(v)}, json=K_35)
    assert r.status_code == 200
    assert seen == [[("gains", "pending")]]
    assert (_audit(client)[0]["status"], _audit(client)[0]["applied"]) == ("applied", True)


def test_when_the_audit_cannot_be_written_nothing_is_sent(client):
    v = client.get("/api/gains").json()["version"]
    sent = len(client.ctl.sent)
    _store_refuses(client, True)
    r = client.put("/api/gains", headers={"If-Match": str(v)}, json=K_35)
    assert r.status_code == 503 and "nothing was sent" in r.json()["detail"]
    r = client.put("/api/mode", json={"humrac": True, "reason": "test"})
    assert r.status_code == 503
    r = client.post("/api/estop/reset")
    assert r.status_code == 503
    assert len(client.ctl.sent) == sent
    _store_refuses(client, False)
    assert client.get("/api/gains").json()["version"] == v and client.get("/api/mode").json()["humrac"] is False
    assert [e for e in _audit(client) if e["action"] in ("gains", "humrac")] == []


def test_the_estop_latches_whatever_the_store_and_is_audited_once_it_can_be(client):
    _store_refuses(client, True)
    r = client.post("/api/estop")
    assert r.status_code == 200 and client.ctl.loop.state.safety.estop
    assert client.store.flush_deferred() == 1        # (what /api/status calls and reports as audit_waiting)
    _store_refuses(client, False)
    assert client.store.flush_deferred() == 0
    e = _audit(client)[0]
    assert (e["action"], e["new"], e["status"]) == ("estop", True, "applied") and "written late" in e["detail"]


def test_an_unanswered_change_is_marked_unconfirmed(client):
    v = client.get("/api/gains").json()["version"]
    client.ctl.answering = False
    r = client.put("/api/gains", headers={"If-Match": str(v)}, json=K_35)
    assert r.status_code == 409 and "did not confirm" in r.json()["detail"]
    assert _audit(client)[0]["status"] == "unconfirmed"
    client.ctl.answering = True
    r = client.put("/api/mode", json={"impedance": "viscimp", "reason": "test"})
    assert r.status_code == 200
    entries = _audit(client)
    assert [(e["action"], e["status"]) for e in entries[:2]] == [("impedance", "applied"), ("gains", "unconfirmed")]


def test_only_a_pending_entry_may_change_and_only_once(tmp_path):
    s = Store(tmp_path / "s.sqlite3")
    done = s.audit("anna", "gains", 1, 2, applied=True)
    with pytest.raises(sqlite3.IntegrityError):
        s.audit_outcome(done.id, "refused")
    p = s.audit_pending("anna", "gains", 2, 3)
    s.audit_outcome(p.id, "applied")
    with pytest.raises(sqlite3.IntegrityError):
        s.audit_outcome(p.id, "refused")
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        s._db.execute("UPDATE audit SET new = '9' WHERE id = ?", (p.id,))
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        s._db.execute("UPDATE audit SET applied = 1 WHERE id = ?", (done.id,))
    assert [e.status for e in s.audit_entries()] == ["applied", "applied"]


def _session(client) -> int:
    sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
    return client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "quick"}).json()["id"]


def test_a_stop_the_store_cannot_record_is_503_and_pressing_stop_again_finishes_it(client):
    sess = _session(client)
    t = client.post(f"/api/sessions/{sess}/trials", json={"step_index": 0}).json()
    assert client.ctl.loop.trial_id == t["id"]
    _store_refuses(client, True)
    r = client.post(f"/api/trials/{t['id']}/stop", json={})
    assert r.status_code == 503 and "press stop again" in r.json()["detail"]
    assert client.ctl.loop.trial_id == 0                      # the controller stopped tagging
    _store_refuses(client, False)
    assert client.get(f"/api/trials/{t['id']}").json()["trial"]["status"] == "running"
    r = client.post(f"/api/trials/{t['id']}/stop", json={})
    assert r.status_code == 200 and r.json()["trial"]["status"] == "done"
    assert [e["action"] for e in _audit(client)].count("trial.stop") == 1


def test_a_start_the_store_cannot_record_sends_nothing(client):
    sess = _session(client)
    sent = len(client.ctl.sent)
    _store_refuses(client, True)
    r = client.post(f"/api/sessions/{sess}/trials", json={"step_index": 0})
    assert r.status_code == 503
    assert [c["op"] for c in client.ctl.sent[sent:]] == []
    _store_refuses(client, False)
    assert client.get(f"/api/sessions/{sess}").json()["trials"] == [] and client.ctl.loop.trial_id == 0


def test_an_unconfirmed_start_is_stopped_at_the_controller_and_recorded_as_aborted(client):
    sess = _session(client)
    real_send = client.ctl.send

    def late(command, timeout_s=1.0):
        reply = real_send(command, timeout_s)     # the controller starts the trial, the answer is lost
        if command["op"] == "trial_start":
            return type(reply)(False, "the controller did not answer within 2 s", {"unconfirmed": True})
        return reply

    client.ctl.send = late
    r = client.post(f"/api/sessions/{sess}/trials", json={"step_index": 0})
    assert r.status_code == 409
    assert client.ctl.loop.trial_id == 0
    assert [t["status"] for t in client.get(f"/api/sessions/{sess}").json()["trials"]] == ["aborted"]


def test_no_trial_starts_below_the_disk_minimum(client):
    sess = _session(client)
    client.app.state.settings = client.app.state.settings.model_copy(update={"trial_min_bytes": 10**18})
    sent = len(client.ctl.sent)
    r = client.post(f"/api/sessions/{sess}/trials", json={"step_index": 0})
    assert r.status_code == 507 and "free space" in r.json()["detail"] and "MB free" in r.json()["detail"]
    assert client.ctl.sent[sent:] == [] and client.get(f"/api/sessions/{sess}").json()["trials"] == []
