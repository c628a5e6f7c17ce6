"""``/api/gains``, ``/api/mode``, ``/api/estop``, ``/api/audit`` against the controller's own command handling."""

from __future__ import annotations

import json
import os
import time

import pytest
from fastapi.testclient import TestClient

from controller.law.params import ControllerConfig, GainSchedule
from server.settings import Settings
from server.telemetry import Telemetry
from sessions.store import Store
from tests.support.fakes import FakeController, add_users, login, make_app


@pytest.fixture
def ctl():
    return FakeController()


@pytest.fixture
def store():
    s = Store(":memory:")
    add_users(s)
    return s


@pytest.fixture
def client(store, ctl):
    c = TestClient(make_app(store, ctl))
    login(c, "therapist")
    return c


def test_get_gains_has_version_etag_and_table_i(client):
    r = client.get("/api/gains")
    assert r.status_code == 200
    body = r.json()
    assert body["version"] == 1 and r.headers["etag"] == '"1"'
    assert body["schedule"]["state1"]["K"] == 3.84  # Table I


def test_put_changes_one_gain_and_audits_it(client, ctl, store):
    r = client.put("/api/gains", headers={"If-Match": '"1"'},
                   json={"schedule": {"state2": {"K": 2.5}}, "reason": "more push-off"})
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 2 and r.json()["schedule"]["state2"]["K"] == 2.5
    assert ctl.loop.config.schedule.state2.K == 2.5 and ctl.loop.config.schedule.version == 2
    assert ctl.loop.config.schedule.state1 == GainSchedule().state1  # the rest unchanged
    (entry,) = client.get("/api/audit").json()
    assert entry["user"] == "therapist" and entry["action"] == "gains" and entry["applied"]
    assert entry["old"]["state2"]["K"] == 2.09 and entry["new"]["state2"]["K"] == 2.5
    assert entry["reason"] == "more push-off"


def test_stale_version_is_409_and_nothing_sent(client, ctl):
    ok = client.put("/api/gains", headers={"If-Match": "1"}, json={"schedule": {"state1": {"K": 4}}, "reason": "test"})
    assert ok.status_code == 200
    n = len(ctl.sent)
    r = client.put("/api/gains", headers={"If-Match": "1"}, json={"schedule": {"state1": {"K": 5}}, "reason": "test"})
    assert r.status_code == 409 and r.json()["detail"]["version"] == 2
    assert len(ctl.sent) == n and ctl.loop.config.schedule.state1.K == 4


def test_missing_or_malformed_if_match(client, ctl):
    assert client.put("/api/gains", json={"schedule": {}}).status_code == 428
    assert client.put("/api/gains", headers={"If-Match": "abc"}, json={"schedule": {}}).status_code == 422
    assert ctl.sent == []


def test_invalid_gains_are_422_naming_field_value_bound_and_nothing_applied(client, ctl, store):
    before = ctl.loop.config
    r = client.put("/api/gains", headers={"If-Match": "1"},
                   json={"schedule": {"state1": {"K": 99, "B": -1}, "state3": {"theta_set_deg": "x"}},
                         "reason": "test"})
    assert r.status_code == 422
    problems = {p["field"]: p for p in r.json()["detail"]["problems"]}
    assert problems["state1.K"]["value"] == 99 and problems["state1.K"]["bound"] == "<= 10"
    assert problems["state1.K"]["message"] == "K in state 1 must be at most 10 Nm/deg; you entered 99"
    assert problems["state1.B"]["bound"] == ">= 0"
    assert "state3.theta_set_deg" in problems
    assert ctl.sent == [] and ctl.loop.config is before and store.audit_entries() == []


def test_cross_field_rule_and_config_rule_are_422(store):
    ctl = FakeController(ControllerConfig(gain_scale=5.0))
    c = TestClient(make_app(store, ctl))
    login(c, "therapist")
    r = c.put("/api/gains", headers={"If-Match": "1"}, json={"schedule": {"state1": {"exit_theta_deg": 30}},
                                                                    "reason": "test"})
    assert r.status_code == 422 and "state2.exit_theta_deg" in r.text
    r = c.put("/api/gains", headers={"If-Match": "1"}, json={"schedule": {"state1": {"k_GTO": 0.4}}, "reason": "test"})
    assert r.status_code == 422 and "gain_scale" in r.text
    assert ctl.sent == []


def test_non_finite_and_odd_bodies_are_4xx_not_500(client, ctl):
    for body in ('{"schedule": {"state1": {"K": NaN}}}', '{"schedule": {"state1": {"K": Infinity}}}',
                 '{"schedule": NaN}', '{"schedule": [1]}', "[]", "not json", '{"schedule": {"state9": {}}}'):
        r = client.put("/api/gains", headers={"If-Match": "1", "Content-Type": "application/json"},
                       content=body.replace("}}}", "}}, \"reason\": \"test\"}"))
        assert r.status_code == 422, (body, r.status_code, r.text)
    assert ctl.sent == []


def test_controller_refusal_is_409_and_audited_not_applied(client, ctl, store):
    ctl.answering = False
    r = client.put("/api/gains", headers={"If-Match": "1"}, json={"schedule": {"state1": {"K": 4}}, "reason": "test"})
    assert r.status_code == 409 and "did not answer" in r.json()["detail"]
    (entry,) = store.audit_entries()
    assert not entry.applied and "did not answer" in entry.detail


def test_no_controller_is_503(store):
    c = TestClient(make_app(store, Telemetry(Settings(shm_name=None))))
    login(c, "therapist")
    assert c.get("/api/gains").status_code == 503
    assert c.post("/api/estop").status_code == 503


def test_mode_switches_impedance_and_humrac(client, ctl):
    assert client.get("/api/mode").json() == {"impedance": "neurimp", "humrac": False, "version": 1}
    r = client.put("/api/mode", json={"impedance": "viscimp", "humrac": True, "reason": "compare"})
    assert r.status_code == 200 and r.json() == {"impedance": "viscimp", "humrac": True, "version": 2}
    assert ctl.loop.config.humrac_enabled and ctl.loop.config.schedule.impedance == "viscimp"
    actions = [e["action"] for e in client.get("/api/audit").json()]
    assert actions == ["humrac", "impedance"]
    assert client.put("/api/mode", json={"impedance": "pid"}).status_code == 422
    assert client.put("/api/mode", json={}).status_code == 422
    assert client.put("/api/mode", json={"humrac": "yes"}).status_code == 422


def test_every_gain_or_mode_change_needs_a_reason(client, ctl, store):
    for path, body, headers in (("/api/gains", {"schedule": {"state3": {"k_i": 5}}}, {"If-Match": "1"}),
                                ("/api/mode", {"humrac": True}, {}), ("/api/mode", {"impedance": "viscimp"}, {})):
        for reason in (None, "", "   "):
            r = client.put(path, json=body if reason is None else {**body, "reason": reason}, headers=headers)
            assert r.status_code == 422, (path, reason, r.text)
            (p,) = r.json()["detail"]["problems"]
            assert p["field"] == "reason" and "needs a reason" in p["message"]
    assert ctl.sent == [] and store.audit_entries() == []


def test_estop_latches_and_resets(client, ctl):
    assert client.post("/api/estop").json() == {"estop": True, "by": "therapist", "trial_id": None}
    assert ctl.loop.state.safety.estop
    assert client.post("/api/estop/reset").json() == {"estop": False, "by": "therapist", "trial_id": None}
    assert not ctl.loop.state.safety.estop
    assert [e["new"] for e in client.get("/api/audit").json()] == [False, True]


def test_gains_meta_lists_units_bounds_defaults(client):
    meta = client.get("/api/gains/meta").json()
    k = next(f for f in meta["fields"] if f["name"] == "K")
    assert k["unit"] == "Nm/deg" and k["min"] == 0 and k["max"] == 10
    assert set(meta["states"]) == {"state1", "state2", "state3", "state4"}
    assert meta["defaults"]["state4"]["K"] == 0.18
    assert meta["confirm_factor"] == 2.0


def test_status_says_whether_the_recorder_is_alive(store):
    client = TestClient(make_app(store, Telemetry(Settings(shm_name=None))))
    login(client, "viewer")
    data_dir = client.app.state.settings.data_dir
    assert client.get("/api/status").json()["recorder"] == {"known": False, "alive": False, "age_s": None,
                                                            "recording": []}
    (data_dir / "recordings").mkdir(parents=True, exist_ok=True)
    (data_dir / "recordings" / "recorder.json").write_text(json.dumps({"at": time.time(), "open": {"7": {}}}))
    rec = client.get("/api/status").json()["recorder"]
    assert rec["known"] and rec["alive"] and rec["recording"] == [7]
    stale = data_dir / "recordings" / "recorder.json"
    stale.write_text(json.dumps({"at": time.time() - 60, "open": {}}))
    os.utime(stale, (time.time() - 60, time.time() - 60))   # neither written nor renewed for a minute
    assert client.get("/api/status").json()["recorder"]["alive"] is False
