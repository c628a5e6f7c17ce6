"""Accounts and sessions: hashing, cookie flags, CSRF, Origin, rate limit, first-admin setup, the CLI."""

from __future__ import annotations

import io
import sys
import types

import pytest
from fastapi.testclient import TestClient

from server import auth, users_cli
from sessions.store import Store, open_store
from tests.support.disk import fill, small_tmpfs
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


def test_text_appended_to_a_stolen_device_cookie_opens_no_new_window(client):
    assert client.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD}).status_code == 200
    stolen = client.cookies.get(auth.DEVICE_COOKIE)
    assert stolen
    thief = TestClient(client.app, base_url="http://127.0.0.1:8000")
    codes = []
    for i in range(6):
        thief.cookies.set(auth.DEVICE_COOKIE, f"{stolen}~junk{i}", path="/api/auth")
        codes.append(thief.post("/api/auth/login", json={"username": "therapist", "password": "guess"}).status_code)
    assert codes == [401] * 3 + [429] * 3      # the limit of make_app: 3 a minute, keyed on the account's entry


def test_a_short_device_key_is_replaced_atomically_and_never_signs(tmp_path):
    (tmp_path / "device.key").write_bytes(b"")            # a first start on a full disk left it empty
    keys = auth.DeviceKeys.in_dir(tmp_path)
    assert len((tmp_path / "device.key").read_bytes()) == auth.DEVICE_KEY_BYTES
    assert [p.name for p in tmp_path.iterdir()] == ["device.key"]   # no temporary file left
    forged = auth.DeviceKeys(b"").add(None, "therapist")              # what an empty key would have signed
    assert not keys.knows(forged, "therapist")
    assert auth.DeviceKeys.in_dir(tmp_path).knows(keys.add(None, "therapist"), "therapist")   # kept from now on
    assert (tmp_path / "device.key").stat().st_mode & 0o777 == 0o600


def test_a_device_key_that_cannot_be_written_is_kept_in_memory(tmp_path, capfd):
    with small_tmpfs(tmp_path, "1m") as mnt:
        fill(mnt / "filler")
        keys = auth.DeviceKeys.in_dir(mnt)
        assert not (mnt / "device.key").exists() and [p.name for p in mnt.iterdir()] == ["filler"]
        assert "device cookies last until this server stops" in capfd.readouterr().err
        assert keys.knows(keys.add(None, "anna"), "anna") and not keys.knows(auth.DeviceKeys(b"").add(None, "anna"),
                                                                               "anna")
