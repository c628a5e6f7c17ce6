"""The dashboard API against a real `kneetune serve`: uvicorn on a free port, the controller on the simulator."""

from __future__ import annotations

import itertools
import json
import time

import httpx
import pytest
from websockets.sync.client import connect

from tests.support.serve import login, wait_controller

pytestmark = pytest.mark.slow


@pytest.fixture
def therapist(served):
    with httpx.Client(base_url=served.url, timeout=10) as c:
        login(c, "therapist")
        wait_controller(c)
        yield c


def _frames(served, client, seconds: float) -> list[dict]:
    cookie = "; ".join(f"{k}={v}" for k, v in client.cookies.items())
    out = []
    with connect(f"ws://127.0.0.1:{served.port}/api/stream", additional_headers={"Cookie": cookie},
                 open_timeout=5) as ws:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            out.append(json.loads(ws.recv(timeout=5)))
            out[-1]["received_ns"] = time.monotonic_ns()
    return out


def test_status_shows_a_running_loop(therapist):
    c = therapist.get("/api/status").json()["controller"]
    assert c["running"] and c["plant"] == "sim" and 900 < c["loop_hz"] < 1100
    # the walking patient's state began under a few seconds ago, the knee within its range in it
    assert 0 <= c["state_since_s"] < 10 and -10 < c["state_knee_low_deg"] <= c["state_knee_peak_deg"] < 120, c


def test_anonymous_is_refused_everywhere(served):
    with httpx.Client(base_url=served.url, timeout=10) as c:
        for method, path in [("GET", "/api/status"), ("GET", "/api/gains"), ("PUT", "/api/gains"),
                             ("POST", "/api/estop"), ("GET", "/api/audit"), ("GET", "/api/view")]:
            assert c.request(method, path, json={}).status_code == 401, path


def test_websocket_streams_at_50_per_second(served, therapist):
    frames = _frames(served, therapist, 2.0)
    assert len(frames) >= 70, len(frames)  # 50/s nominal
    samples = sum(len(f["t_s"]) for f in frames)
    span = frames[-1]["t_s"][-1] - frames[0]["t_s"][0]
    assert samples / span >= 240
    latency_ms = sorted((f["received_ns"] - f["tick_wake_ns"]) / 1e6 for f in frames)
    # same clock on both ends: positive and far below a second (the figure itself is `bench stream`'s)
    assert 0 < latency_ms[len(latency_ms) // 2] < 1000, latency_ms


def test_gain_change_takes_effect_and_is_audited(served, therapist):
    g = therapist.get("/api/gains").json()
    v = g["version"]
    # A lower swing-flexion exit angle (a threshold: in force at once) and a stiffer state 1
    # (in force at the next entry into state 1).
    r = therapist.put("/api/gains", headers={"If-Match": str(v)},
                      json={"schedule": {"state3": {"exit_theta_deg": 35}, "state1": {"K": 3.5}},
                            "reason": "live test"})
    assert r.status_code == 200, r.text
    assert r.json()["version"] == v + 1
    frames = _frames(served, therapist, 4.0)
    after = [f for f in frames if f["schedule_version"] == v + 1]
    assert after, "telemetry never showed the new schedule version"
    states = [s for f in after for s in f["gait_state"]]
    entered_1 = any(a != 1 and b == 1 for a, b in itertools.pairwise(states))
    assert 4 in states and entered_1, sorted(set(states))
    entry = therapist.get("/api/audit", params={"action": "gains"}).json()[0]
    assert entry["applied"] and entry["new"]["version"] == v + 1 and entry["reason"] == "live test"
    assert entry["old"]["state3"]["exit_theta_deg"] == g["schedule"]["state3"]["exit_theta_deg"]


def test_invalid_and_stale_change_nothing(therapist):
    g = therapist.get("/api/gains").json()
    r = therapist.put("/api/gains", headers={"If-Match": str(g["version"])},
                      json={"schedule": {"state2": {"b_MS": 5}}, "reason": "live test"})
    assert r.status_code == 422
    (p,) = r.json()["detail"]["problems"]
    assert p["field"] == "state2.b_MS" and p["value"] == 5 and p["bound"] == "<= 1"
    r = therapist.put("/api/gains", headers={"If-Match": str(g["version"] - 1)},
                      json={"schedule": {"state2": {"b_MS": 0.5}}, "reason": "live test"})
    assert r.status_code == 409
    assert therapist.get("/api/gains").json() == g


def test_humrac_and_estop_round_trip_through_the_controller(therapist):
    assert therapist.put("/api/mode", json={"humrac": True, "reason": "live test"}).json()["humrac"] is True
    assert therapist.get("/api/status").json()["controller"]["humrac_enabled"] in (True, None)
    assert therapist.put("/api/mode", json={"humrac": False, "reason": "live test"}).json()["humrac"] is False
    assert therapist.post("/api/estop").status_code == 200
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and not therapist.get("/api/status").json()["safety"]["estop"]:
        time.sleep(0.1)
    assert therapist.get("/api/status").json()["safety"]["estop"] is True
    assert therapist.post("/api/estop/reset").status_code == 200
    actions = [e["action"] for e in therapist.get("/api/audit").json()[:4]]
    assert actions == ["estop", "estop", "humrac", "humrac"]


def test_bench_stream_reports_rate_latency_cpu_and_loop_timing():
    from server.bench.stream import run

    r = run(clients=2, seconds=3.0)
    assert len(r["clients"]) == 2
    for c in r["clients"]:
        assert c["msg_per_s"] > 40 and 0 < c["latency_ms_p50"] < 100
    assert 0 < r["server_cpu_pct"] < 100 and r["loop_ticks"] > 2500 and r["loop_period_err_p99_us"] > 0
