"""Falls outside a trial become timed safety events, read by ``GET /api/safety-events`` (a real SQLite file).

The fall count comes from a stand-in for the controller's ring (what `Telemetry.status` publishes);
the log, the clinic and the route are the real ones.
"""

from __future__ import annotations

import time

from server import fall_log
from server.fall_log import FallLog
from sessions.clinic import Clinic
from tests.support.clinical import QUICK_PROTOCOL, SUBJECT, make_client, write_protocol
from tests.support.fakes import login


class Ring:
    """What the controller publishes about the simulated patient: its fall count since it started."""

    def __init__(self):
        self.falls = 0

    def status(self) -> dict:
        return {"patient": {"falls": self.falls, "fallen": False, "contacts": []}}


def _until(cond, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_each_fall_outside_a_trial_is_stored_with_its_time_and_none_of_a_trials(tmp_path, monkeypatch):
    monkeypatch.setattr(fall_log, "POLL_S", 0.02)
    write_protocol(tmp_path, QUICK_PROTOCOL)
    client, _ = make_client(tmp_path)
    clinic = Clinic(client.app.state.store)
    ring = Ring()
    log = FallLog(ring, clinic).start()
    try:
        time.sleep(0.1)                       # the count it starts with is no fall
        ring.falls = 2
        before = time.time()
        assert _until(lambda: log.stored == 2)
        events = client.get("/api/safety-events").json()
        assert [e["kind"] for e in events] == ["fall", "fall"]
        assert [e["detail"][-37:] for e in events] == ["(fall 2 since the controller started)",
                                                       "(fall 1 since the controller started)"]
        assert all(e["session_id"] is None and before - 1 <= e["at"] <= time.time() for e in events)
        # while a trial runs its recording times its falls: none stored here, also just after it stopped
        sid = client.post("/api/subjects", json=SUBJECT).json()["id"]
        sess = client.post("/api/sessions", json={"subject_id": sid, "protocol_id": "quick"}).json()["id"]
        tid = client.post(f"/api/sessions/{sess}/trials", json={"step_index": 0}).json()["id"]
        time.sleep(0.1)
        ring.falls = 3
        time.sleep(0.1)
        assert client.post(f"/api/trials/{tid}/stop", json={"abort": True, "reason": "test"}).status_code == 200
        ring.falls = 0                        # the controller restarted: it counts from 0 again
        time.sleep(0.1)
        ring.falls = 1
        assert _until(lambda: log.stored == 3)
        assert len([e for e in client.get("/api/safety-events").json() if e["kind"] == "fall"]) == 3
    finally:
        log.stop()


def test_the_safety_events_route_is_for_signed_in_users_and_bounded(tmp_path):
    client, _ = make_client(tmp_path, role=None)
    assert client.get("/api/safety-events").status_code == 401
    login(client, "viewer")
    assert client.get("/api/safety-events", params={"limit": 0}).status_code == 422
    assert client.get("/api/safety-events").json() == []
