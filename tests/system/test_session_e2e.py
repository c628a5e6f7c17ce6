"""A complete simulated session through the API of a real `kneetune serve` (controller on the simulator,
recorder process, uvicorn): subject, all three conditions of Table III in randomised order, questionnaires,
report, exports; the recorder SIGKILLed mid-trial and the server SIGKILLed mid-trial lose nothing."""

from __future__ import annotations

import io
import json
import os
import signal
import time
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest

from sessions.recorder import read_status
from sessions.recording import read_recording
from tests.support.serve import Served, login, wait_controller

pytestmark = pytest.mark.slow

WALK_S = 3.0
PROTOCOL = {"id": "e2e", "version": 1, "title": "Table III, 2 s per mode (end-to-end test)", "speed_m_s": 0.75,
            "familiarisation": [], "familiarisation_min_s": 0, "mode_min_s": 2.0,
            "conditions": [{"label": "1", "modes": ["viscimp", "neurimp"]},
                           {"label": "2", "modes": ["neurimp", "neurimp+humrac"]},
                           {"label": "3", "modes": ["viscimp", "viscimp+humrac"]}]}


def _child_pid(parent: int, module: str) -> int:
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
            ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and module.encode() in cmd:
            return int(d)
    raise LookupError(f"no child {module} of {parent}")


def _wait(cond, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            v = cond()
            if v:
                return v
        except (httpx.HTTPError, LookupError, OSError):
            pass
        time.sleep(0.1)
    raise TimeoutError(what)


def _check_recording(served, trial: dict) -> np.ndarray:
    rec = read_recording(served.data_dir / trial["recording"])
    assert rec.complete and rec.torn_tail_bytes == 0 and rec.lost_total == 0
    r = rec.records
    assert np.all(r["trial_id"] == trial["id"])
    # every executed tick is there: the tick gaps are exactly the controller's missed deadlines
    gaps = int(np.sum(np.diff(r["tick"]) - 1))
    assert gaps == int(r["overruns"][-1] - r["overruns"][0]), "records missing from the recording"
    # the recording spans the walk: its ticks and the deadlines a busy machine made the loop miss
    missed = int(r["overruns"][-1] - r["overruns"][0])
    assert len(r) + missed >= 0.8 * WALK_S * 1000, (len(r), missed)
    return r


def test_simulated_session_end_to_end(tmp_path):
    (tmp_path / "protocols").mkdir()
    (tmp_path / "protocols" / "e2e.json").write_text(json.dumps(PROTOCOL))
    served = Served(tmp_path)
    try:
        served.wait_ready()
        with httpx.Client(base_url=served.url, timeout=20) as c:
            login(c, "therapist")
            wait_controller(c)
            subj = c.post("/api/subjects", json={"code": "A01", "height_m": 1.86, "mass_kg": 75, "prosthetic_side":
                                                 "right", "amputation_level": "knee disarticulation"})
            assert subj.status_code == 201, subj.text
            r = c.post("/api/sessions", json={"subject_id": subj.json()["id"], "protocol_id": "e2e",
                                              "randomise": True, "blinded": True, "seed": 8})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            plan = r.json()["plan"]
            walked, records = 0, {}
            for step in plan["steps"]:
                state = c.get(f"/api/sessions/{sid}").json()
                assert state["progress"]["current"] == step["index"]
                if step["kind"] == "questionnaire":
                    form = c.get(f"/api/sessions/{sid}/questionnaire/{step['index']}").json()
                    assert form["blinded"] and "the second mode" in form["items"][-1]["choices"][1]["label"]
                    bad = c.post(f"/api/sessions/{sid}/responses", json={"step_index": step["index"],
                                                                         "answers": {"A1": 7}})
                    assert bad.status_code == 422
                    assert "answers.A1" in [p["field"] for p in bad.json()["detail"]["problems"]]
                    answers = {"A1": 4, "A2": 2, "C": 4, "D": "second"}
                    if "humrac" in step["mode_1"] + step["mode_2"]:
                        answers["B"] = 1
                    r = c.post(f"/api/sessions/{sid}/responses", json={"step_index": step["index"],
                                                                       "answers": answers})
                    assert r.status_code == 201, r.text
                    continue
                r = c.post(f"/api/sessions/{sid}/trials", json={"step_index": step["index"]})
                assert r.status_code == 201, r.text
                trial = r.json()
                assert c.get("/api/mode").json()["humrac"] == ("humrac" in step["mode"])
                if walked == 1:     # the recorder dies mid-trial; kneetune serve restarts it
                    old = _child_pid(served.proc.pid, "sessions.recorder")
                    os.kill(old, signal.SIGKILL)
                    # a busy machine may take longer than the walk to restart it: nothing is lost while
                    # the ring (32 s) holds the ticks, and the stop waits for the end marker only briefly
                    _wait(lambda old=old: (read_status(served.data_dir) or {}).get("pid") not in (None, old), 60,
                          "the recorder came back")
                if walked == 3:     # the server dies mid-trial; the recording goes on
                    os.kill(_child_pid(served.proc.pid, "server.process"), signal.SIGKILL)
                    time.sleep(0.5)
                    _wait(lambda: c.get("/api/status").status_code == 200, 60, "the server came back")
                timer = c.get(f"/api/sessions/{sid}").json()["timer"]
                assert timer["trial_id"] == trial["id"] and timer["min_duration_s"] == 2.0
                time.sleep(max(0.0, WALK_S - (time.time() - trial["started_at"])))
                r = c.post(f"/api/trials/{trial['id']}/stop", json={})
                assert r.status_code == 200, r.text
                assert r.json()["recording_complete"], r.json()
                records[trial["id"]] = len(_check_recording(served, trial))
                walked += 1
            state = c.get(f"/api/sessions/{sid}").json()
            assert state["progress"]["complete"] and walked == 6
            job = c.post(f"/api/sessions/{sid}/report", json={}).json()
            job = _wait(lambda: (j := c.get(f"/api/reports/{job['id']}").json())["state"] != "running" and j,
                        120, "the report")
            assert job["state"] == "done", job
            html = c.get(f"/api/reports/{job['id']}/report.html").text
            assert "Table IV analogue" in html and html.count("<svg") == 3 and "randomised (seed 8)" in html
            assert c.get(f"/api/reports/{job['id']}/report.pdf").content.startswith(b"%PDF")
            t0 = state["trials"][0]
            csv_text = c.get(f"/api/trials/{t0['id']}/export.csv").text
            assert len(csv_text.splitlines()) >= records[t0["id"]]      # a row per record, and a header
            assert c.get(f"/api/trials/{t0['id']}/export.c3d").status_code == 200
            z = zipfile.ZipFile(io.BytesIO(c.get(f"/api/sessions/{sid}/archive.zip").content))
            doc = json.loads(z.read("session.json"))
            assert len(doc["trials"]) == 6 and all(a["recording_complete"] for a in doc["analysis"].values())
            assert b"therapist" not in z.read("session.json")
            audit = [e["action"] for e in c.get("/api/audit?limit=200").json()]
            assert audit.count("trial.start") == 6 and "humrac" in audit and "report.build" in audit
        assert "the recorder killed by SIGKILL; restarting it" in served.log()
    finally:
        served.stop()
