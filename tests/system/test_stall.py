"""A controller stalled mid-trial (``SIGSTOP``) through a real `kneetune serve`: the strip's status says so while
it lasts, and the trial keeps it as a safety event that the report shows."""

from __future__ import annotations

import json
import os
import signal
import time

import httpx
import pytest

from sessions.clinic import Clinic
from sessions.store import open_store
from tests.support.serve import login, serving, wait_controller

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

PROTOCOL = {"id": "stall", "version": 1, "title": "one short walk", "speed_m_s": 0.75,
            "familiarisation": [], "familiarisation_min_s": 0, "mode_min_s": 0,
            "conditions": [{"label": "1", "modes": ["viscimp", "neurimp"]}]}
STALL_S = 1.0   # longer than the heartbeat timeout (0.5 s): the controller reads as not running


def test_a_stalled_controller_is_shown_live_and_recorded_as_a_safety_event_of_the_trial(tmp_path):
    (tmp_path / "protocols").mkdir()
    (tmp_path / "protocols" / "stall.json").write_text(json.dumps(PROTOCOL))
    with serving(tmp_path) as served, httpx.Client(base_url=served.url, timeout=30) as c:
        login(c, "therapist")
        pid = wait_controller(c)["controller"]["pid"]
        subj = c.post("/api/subjects", json={"code": "ST1", "height_m": 1.8, "mass_kg": 80,
                                             "prosthetic_side": "left", "amputation_level": "transfemoral"}).json()
        sess = c.post("/api/sessions", json={"subject_id": subj["id"], "protocol_id": "stall"}).json()
        trial = c.post(f"/api/sessions/{sess['id']}/trials", json={"step_index": 0})
        assert trial.status_code == 201, trial.text
        trial = trial.json()
        time.sleep(1.0)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(0.7 * STALL_S)
            during = c.get("/api/status").json()["controller"]
        finally:
            time.sleep(0.3 * STALL_S)
            os.kill(pid, signal.SIGCONT)
        assert during["stalled"] is True and during["running"] is False and during["lifecycle"] == "running"
        after = c.get("/api/status").json()["controller"]
        assert after["stall_max_ms"] is not None and after["stall_max_ms"] >= 0.8 * STALL_S * 1e3, after
        time.sleep(1.0)
        r = c.post(f"/api/trials/{trial['id']}/stop", json={"accept": True, "reason": "stall tested"})
        assert r.status_code == 200, r.text
        assert r.json()["lost"] == 0 and r.json()["missed_deadlines"] >= 0.8 * STALL_S * 1000
        store = open_store(tmp_path)      # the served file (WAL: read beside the server)
        try:
            events = [e for e in Clinic(store).safety_events(sess["id"]) if e.kind == "controller stall"]
        finally:
            store.close()
        assert len(events) == 1 and events[0].trial_id == trial["id"], events
        longest_ms = float(events[0].detail.split("the longest ")[1].split(" ms")[0])
        assert 0.8 * STALL_S * 1e3 <= longest_ms <= 5 * STALL_S * 1e3, events[0].detail
        job = c.post(f"/api/sessions/{sess['id']}/report", json={}).json()
        deadline = time.monotonic() + 180
        while (job := c.get(f"/api/reports/{job['id']}").json())["state"] == "running":
            assert time.monotonic() < deadline, job
            time.sleep(0.5)
        assert job["state"] == "done", job
        html = c.get(f"/api/reports/{job['id']}/report.html").text
        assert "controller stalled" in html and f"{longest_ms:.0f} ms" in html
