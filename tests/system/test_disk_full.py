"""A real `kneetune serve` whose data directory, store and log sit on a small tmpfs that fills up
during a trial: nothing recorded is lost, nothing applied goes unaudited, nothing dies.

The disk is filled by a file written until ``ENOSPC`` (down to the last page), held full for a
few seconds while the therapist changes gains, switches HuMRAC and latches the e-stop, then
freed. Needs ``mount -t tmpfs`` (root); skipped, saying so, where that is not permitted.
"""

from __future__ import annotations

import json
import os
import time

import httpx
import pytest

from sessions.recorder import read_status
from sessions.recording import count_missing, read_recording
from tests.support.disk import fill, small_tmpfs
from tests.support.serve import Served, login, wait_controller

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

PROTOCOL = {"id": "disk", "version": 1, "title": "two short walks", "speed_m_s": 0.75,
            "familiarisation": [], "familiarisation_min_s": 0, "mode_min_s": 1.0,
            "conditions": [{"label": "1", "modes": ["viscimp", "neurimp"]}]}
FULL_S = float(os.environ.get("KNEETUNE_DISK_FULL_S", "4"))   # held full, s


@pytest.fixture
def small_disk(tmp_path):
    with small_tmpfs(tmp_path) as mnt:
        yield mnt


def _audit(c) -> list[dict]:
    return c.get("/api/audit", params={"limit": 1000}).json()


def test_a_full_data_disk_loses_no_sample_and_no_audit_entry_and_stops_no_process(small_disk, monkeypatch):
    data = small_disk / "data"
    (data / "protocols").mkdir(parents=True)
    (data / "protocols" / "disk.json").write_text(json.dumps(PROTOCOL))
    monkeypatch.setenv("KNEETUNE_TRIAL_MIN_BYTES", "4000000")
    monkeypatch.setenv("KNEETUNE_DISK_WARN_BELOW_BYTES", "8000000")
    served = Served(data)            # its log (stdout and stderr of kneetune serve) is on the same disk
    filler = small_disk / "filler"
    codes: list[tuple[str, int]] = []
    try:
        served.wait_ready()
        with httpx.Client(base_url=served.url, timeout=20) as c:
            login(c, "therapist")
            wait_controller(c)
            disk = c.get("/api/status").json()["disk"]
            assert disk["low"] is False and disk["free_bytes"] > 8_000_000 and disk["trial_min_bytes"] == 4_000_000
            subj = c.post("/api/subjects", json={"code": "D01", "height_m": 1.8, "mass_kg": 80,
                                                 "prosthetic_side": "left", "amputation_level": "transfemoral"})
            sess = c.post("/api/sessions", json={"subject_id": subj.json()["id"], "protocol_id": "disk"}).json()
            r = c.post(f"/api/sessions/{sess['id']}/trials", json={"step_index": 0})
            assert r.status_code == 201, r.text
            trial = r.json()
            time.sleep(1.5)

            filled = fill(filler)
            t_full = time.time()
            status = c.get("/api/status").json()
            assert status["disk"]["low"] is True and status["disk"]["free_bytes"] < 4_000_000
            gains = c.get("/api/gains").json()
            k = gains["schedule"]["state1"]["K"]
            r = c.put("/api/gains", headers={"If-Match": str(gains["version"])},
                      json={"schedule": {"state1": {"K": k + 0.5}}, "reason": "disk full"})
            codes.append(("PUT /api/gains", r.status_code))
            after = c.get("/api/gains").json()
            if r.status_code == 503:     # the audit could not be written: nothing was sent
                assert after["version"] == gains["version"] and "free space" in r.json()["detail"]
            else:
                assert r.status_code == 200 and after["version"] == gains["version"] + 1, r.text
            mode = c.get("/api/mode").json()
            r = c.put("/api/mode", json={"humrac": not mode["humrac"], "reason": "disk full"})
            codes.append(("PUT /api/mode", r.status_code))
            want = mode["humrac"] if r.status_code == 503 else not mode["humrac"]
            assert c.get("/api/mode").json()["humrac"] == want, r.text
            r = c.post("/api/estop")
            codes.append(("POST /api/estop", r.status_code))
            assert r.status_code == 200 and c.get("/api/status").json()["safety"]["estop"] is True
            time.sleep(max(0.0, FULL_S - (time.time() - t_full)))

            os.unlink(filler)
            t_free = time.time()
            end = time.monotonic() + 15
            while time.monotonic() < end:
                st = read_status(data) or {}
                if st.get("at", 0) > t_free and not any(o["pending"] for o in st.get("open", {}).values()):
                    break
                time.sleep(0.2)
            assert c.get("/api/status").json()["audit_waiting"] == 0
            r = c.post("/api/estop/reset")
            codes.append(("POST /api/estop/reset", r.status_code))
            assert r.status_code == 200, r.text
            time.sleep(0.5)
            # the e-stop marked the trial; accepted, so that the next step is due
            r = c.post(f"/api/trials/{trial['id']}/stop", json={"accept": True, "reason": "e-stop tested"})
            codes.append(("POST stop", r.status_code))
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["recording_complete"] and body["lost"] == 0 and body["torn_tail_bytes"] == 0, body

            rec = read_recording(data / trial["recording"])
            missed, lost = count_missing(rec.records)
            assert lost == 0 and rec.lost_total == 0 and rec.missed_deadlines == missed
            t = body["trial"]
            span_ticks = int(rec.records["tick"][-1] - rec.records["tick"][0] + 1)
            assert span_ticks == len(rec.records) + missed
            # the file covers the trial from start to stop, the full seconds included
            assert span_ticks >= 0.9 * (t["ended_at"] - t["started_at"]) * 1000, (span_ticks, t)
            assert t_full - t["started_at"] > 1.0 and t["ended_at"] - t_free > 0.4

            # the next trial does not start on a disk below the minimum a trial needs
            fill(filler)
            r = c.post(f"/api/sessions/{sess['id']}/trials", json={"step_index": 1})
            codes.append(("POST trial (full)", r.status_code))
            assert r.status_code == 507 and "free space" in r.json()["detail"], r.text
            os.unlink(filler)

            audit = _audit(c)
            assert not [e for e in audit if e["status"] == "pending"], audit[:5]
            answered = dict(codes)
            for action, what in (("gains", "PUT /api/gains"), ("humrac", "PUT /api/mode")):   # applied <=> audited
                entries = [e for e in audit if e["action"] == action]
                assert len(entries) == (answered[what] == 200) and all(e["status"] == "applied" for e in entries)
            latched = [e for e in audit if e["action"] == "estop" and e["new"] is True]
            assert latched and latched[0]["status"] == "applied" and latched[0]["at"] < t_free
            for what, code in codes:
                assert code < 500 or code in (503, 507), (what, code)   # 503/507: the disk, said so
            log = served.log()
            assert "recorder exited" not in log and "server process" not in log, log[-3000:]
            assert served.proc.poll() is None
            print(json.dumps({"disk_full_s": round(t_free - t_full, 1), "filled_bytes": filled,
                              "records": len(rec.records), "missed_deadlines": missed, "lost": lost,
                              "answers": codes, "audit_entries": len(audit)}))
    finally:
        if filler.exists():
            filler.unlink()
        served.stop()
