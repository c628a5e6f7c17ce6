"""Accounts and sessions: hashing, cookie flags, CSRF, Origin, rate limit, first-admin setup, the CLI."""

from __future__ import annotations

import io
import sys
import types

import pytest
from fastapi.testclient import TestClient

from server import auth, users_cli
from sessions.store import Store, open_store
from tests.support.fakes import PASSWORD, FakeController, add_users, login, make_app


@pytest.fixture
def store():
    s = Store(":memory:")
    add_users(s)
    return s


@pytest.fixture
def client(store):
    return TestClient(make_app(store, FakeController()), base_url="http://127.0.0.1:8000")


def test_passwords_are_argon2_and_verified():
    h = auth.hash_password("s3cret-pass")
    assert h.startswith("$argon2id$") and "s3cret" not in h
    s = Store(":memory:")
    s.add_user("anna", "viewer", h)
    assert auth.authenticate(s, "anna", "s3cret-pass").name == "anna"
    assert auth.authenticate(s, "anna", "wrong") is None
    assert auth.authenticate(s, "nobody", "s3cret-pass") is None


def test_login_sets_httponly_strict_cookie_and_me_answers(client):
    r = client.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD})
    assert r.status_code == 200
    cookie = r.headers["set-cookie"]
    assert auth.COOKIE_NAME in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    me = client.get("/api/auth/me").json()
    assert me["user"]["role"] == "therapist" and me["csrf_token"] == r.json()["csrf_token"]


def test_wrong_password_is_401_and_logout_ends_the_session(client):
    assert client.post("/api/auth/login", json={"username": "therapist", "password": "nope"}).status_code == 401
    login(client, "therapist")
    assert client.post("/api/auth/logout").status_code == 200
    assert client.get("/api/auth/me").status_code == 401


def test_mutating_request_needs_csrf_token_and_own_origin(client):
    token = login(client, "therapist")
    del client.headers[auth.CSRF_HEADER]
    assert client.post("/api/estop").status_code == 403
    assert client.post("/api/estop", headers={auth.CSRF_HEADER: "forged"}).status_code == 403
    hdr = {auth.CSRF_HEADER: token, "Origin": "http://evil.example"}
    assert client.post("/api/estop", headers=hdr).status_code == 403
    hdr["Origin"] = "http://127.0.0.1:8000"
    assert client.post("/api/estop", headers=hdr).status_code == 200
    assert client.post("/api/auth/login", headers={"Origin": "http://evil.example"},
                       json={"username": "therapist", "password": PASSWORD}).status_code == 403


def test_failed_logins_are_rate_limited_per_name(client):
    for _ in range(3):
        assert client.post("/api/auth/login", json={"username": "admin", "password": "x"}).status_code == 401
    r = client.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    assert r.status_code == 429 and int(r.headers["retry-after"]) > 0
    assert client.post("/api/auth/login", json={"username": "ADMIN", "password": PASSWORD}).status_code == 429


def test_limiter_window_slides():
    now = [0.0]
    lim = auth.LoginLimiter(max_failures=2, window_s=10, clock=lambda: now[0])
    lim.failed("k")
    lim.failed("k")
    assert lim.retry_after_s("k") == pytest.approx(10)
    now[0] = 10.5
    assert lim.retry_after_s("k") == 0


def test_setup_link_creates_the_first_admin_once():
    s = Store(":memory:")
    app = make_app(s, FakeController())
    c = TestClient(app)
    assert c.get("/api/auth/setup").json() == {"needed": True}
    token = app.state.setup_token.issue()
    body = {"token": "wrong", "username": "anna", "password": "long enough pw"}
    assert c.post("/api/auth/setup", json=body).status_code == 403
    assert c.post("/api/auth/setup", json={**body, "token": token, "password": "short"}).status_code == 422
    r = c.post("/api/auth/setup", json={**body, "token": token})
    assert r.status_code == 201 and r.json()["user"]["role"] == "admin"
    assert c.get("/api/auth/me").json()["user"]["name"] == "anna"  # logged in at once
    assert c.post("/api/auth/setup", json={**body, "token": token, "username": "bert"}).status_code == 409
    assert c.get("/api/auth/setup").json() == {"needed": False}
    assert not app.state.setup_token.active


def _cli_args(tmp_path, name="anna", role="therapist"):
    return types.SimpleNamespace(name=name, role=role, data_dir=str(tmp_path))


def test_user_add_reads_the_password_from_stdin(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdin", io.StringIO("a long password\n"))
    assert users_cli.add(_cli_args(tmp_path)) == 0
    s = open_store(tmp_path)
    assert auth.authenticate(s, "anna", "a long password").role == "therapist"
    assert "a long password" not in capsys.readouterr().out
    monkeypatch.setattr(sys, "stdin", io.StringIO("another password\n"))
    assert users_cli.add(_cli_args(tmp_path)) == 1  # taken
    monkeypatch.setattr(sys, "stdin", io.StringIO("short\n"))
    assert users_cli.add(_cli_args(tmp_path, name="bert")) == 1
    assert [u.name for u in open_store(tmp_path).users()] == ["anna"]
