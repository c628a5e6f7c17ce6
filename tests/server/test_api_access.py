"""The auth matrix: anonymous / viewer / therapist / admin x every dashboard route; and no 5xx on fuzzed input."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.law.frames import SensorFrame
from server.accounts import Accounts
from sessions.store import Store
from tests.support.fakes import PASSWORD, FakeController, add_users, login, make_app

# (method, path, body, extra headers): a valid request of each route.
ROUTES = [
    ("GET", "/api/gains", None, {}),
    ("GET", "/api/gains/meta", None, {}),
    ("PUT", "/api/gains", {"schedule": {}, "reason": "test"}, {"If-Match": "1"}),
    ("GET", "/api/mode", None, {}),
    ("PUT", "/api/mode", {"humrac": True, "reason": "test"}, {}),
    ("POST", "/api/estop", None, {}),
    ("POST", "/api/estop/reset", None, {}),
    ("GET", "/api/tare", None, {}),
    ("POST", "/api/tare", None, {}),
    ("GET", "/api/audit", None, {}),
    ("GET", "/api/users", None, {}),
    ("POST", "/api/users", {"name": "newbie", "role": "viewer", "password": "long password"}, {}),
    ("GET", "/api/auth/me", None, {}),
    ("PUT", "/api/auth/me/language", {"language": "de"}, {}),
    ("PUT", "/api/auth/me/password", {"current_password": PASSWORD, "new_password": PASSWORD}, {}),
    ("PUT", "/api/users/1/role", {"role": "viewer"}, {}),
    ("PUT", "/api/users/1/password", {"password": "long password"}, {}),
    ("GET", "/api/view", None, {}),
    ("GET", "/api/tuning/jobs", None, {}),
]
NEEDS = {"GET /api/gains": "viewer", "GET /api/gains/meta": "viewer", "GET /api/mode": "viewer",
         "GET /api/audit": "viewer", "GET /api/auth/me": "viewer", "GET /api/view": "viewer",
         "PUT /api/gains": "therapist", "PUT /api/mode": "therapist", "POST /api/estop": "viewer",
         "POST /api/estop/reset": "therapist", "GET /api/users": "admin", "POST /api/users": "admin",
         "GET /api/tare": "viewer", "POST /api/tare": "therapist", "PUT /api/auth/me/language": "viewer",
         "GET /api/tuning/jobs": "viewer", "PUT /api/auth/me/password": "viewer",
         "PUT /api/users/1/role": "admin", "PUT /api/users/1/password": "admin"}
RANK = {"anonymous": -1, "viewer": 0, "therapist": 1, "admin": 2}


def _client(role: str) -> TestClient:
    s = Store(":memory:")
    add_users(s)
    fc = FakeController()
    fc.loop.plant = _StillKnee()  # IMUs to tare, and a subject standing still
    fc.loop._frame = SensorFrame()
    c = TestClient(make_app(s, fc))
    if role != "anonymous":
        login(c, role)
    return c


class _StillKnee:
    """A plant with IMUs to tare (the tare starts; this controller publishes no outcome: 202)."""

    def begin_tare(self) -> None:
        pass

    def finish_tare(self) -> dict:
        return {}


@pytest.mark.parametrize("role", list(RANK))
def test_every_route_admits_exactly_its_roles(role):
    c = _client(role)
    for method, path, body, headers in ROUTES:
        needed = NEEDS[f"{method} {path}"]
        r = c.request(method, path, json=body, headers=headers)
        if role == "anonymous":
            expected = {401}
        elif RANK[role] < RANK[needed]:
            expected = {403}
        else:
            expected = {200, 201, 202}
        assert r.status_code in expected, (role, method, path, r.status_code, r.text)


def test_delete_user_is_admin_only_and_not_self():
    s = Store(":memory:")
    add_users(s)
    ids = {u.name: u.id for u in Accounts(s).users()}
    c = TestClient(make_app(s, FakeController()))
    assert c.delete(f"/api/users/{ids['viewer']}").status_code == 401
    login(c, "therapist")
    assert c.delete(f"/api/users/{ids['viewer']}").status_code == 403
    login(c, "admin")
    assert c.delete(f"/api/users/{ids['admin']}").status_code == 409
    assert c.delete("/api/users/99999").status_code == 404
    assert c.delete(f"/api/users/{ids['viewer']}").status_code == 200
    assert [u.name for u in Accounts(s).users()] == ["admin", "therapist"]


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.sampled_from(["schedule", "state1", "state4", "K", "exit_dtheta_deg_s", "impedance", "humrac",
                         "reason", "name", "role", "password", "username", "token", "x"]), inner, max_size=4),
    max_leaves=12)


@pytest.fixture(scope="module")
def admin_client():
    return _client("admin")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(route=st.sampled_from([*ROUTES, ("DELETE", "/api/users/0", None, {}), ("POST", "/api/auth/login", None, {}),
                              ("POST", "/api/auth/setup", None, {})]),
       body=_json, if_match=st.one_of(st.none(), st.text(max_size=6)),
       query=st.dictionaries(st.sampled_from(["limit", "before", "action"]), st.text(max_size=6), max_size=2))
def test_fuzzed_requests_never_get_a_5xx(admin_client, route, body, if_match, query):
    method, path, _, _ = route
    headers = {"Content-Type": "application/json"}
    if if_match is not None and if_match.isprintable() and if_match.isascii():
        headers["If-Match"] = if_match
    r = admin_client.request(method, path, content=json.dumps(body), headers=headers, params=query)
    assert r.status_code < 500, (method, path, body, r.status_code, r.text)


def test_security_headers():
    c = _client("viewer")
    r = c.get("/api/gains")
    assert r.headers["x-frame-options"] == "DENY" and r.headers["cache-control"] == "no-store"
    csp = r.headers["content-security-policy"]
    assert "frame-ancestors 'none'" in csp and "script-src 'self';" in csp


def test_every_dashboard_operation_is_in_the_matrix():
    app = make_app(Store(":memory:"), FakeController())
    mine = ("/api/auth", "/api/users", "/api/gains", "/api/mode", "/api/estop", "/api/audit", "/api/view",
            "/api/tare")
    ops = {f"{m.upper()} {p}" for p, item in app.openapi()["paths"].items() for m in item if p.startswith(mine)}
    covered = set(NEEDS) | {"POST /api/auth/login", "POST /api/auth/logout", "GET /api/auth/setup",
                            "POST /api/auth/setup", "DELETE /api/users/{user_id}",
                            "PUT /api/users/{user_id}/role", "PUT /api/users/{user_id}/password"}
    assert ops <= covered, ops - covered
