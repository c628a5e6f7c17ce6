"""Accounts and sessions: hashing, cookie flags, CSRF, Origin, rate limit, first-admin setup, the CLI."""

from __future__ import annotations

import io
import sys
import types

import pytest
from fastapi.testclient import TestClient

from server import auth, users_cli
from server.accounts import Accounts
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
    accounts = Accounts(Store(":memory:"))
    accounts.add_user("anna", "viewer", h)
    assert auth.authenticate(accounts, "anna", "s3cret-pass").name == "anna"
    assert auth.authenticate(accounts, "anna", "wrong") is None
    assert auth.authenticate(accounts, "nobody", "s3cret-pass") is None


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
    accounts = Accounts(open_store(tmp_path))
    assert auth.authenticate(accounts, "anna", "a long password").role == "therapist"
    assert "a long password" not in capsys.readouterr().out
    monkeypatch.setattr(sys, "stdin", io.StringIO("another password\n"))
    assert users_cli.add(_cli_args(tmp_path)) == 1  # taken
    monkeypatch.setattr(sys, "stdin", io.StringIO("short\n"))
    assert users_cli.add(_cli_args(tmp_path, name="bert")) == 1
    assert [u.name for u in Accounts(open_store(tmp_path)).users()] == ["anna"]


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


def _other(client) -> TestClient:
    return TestClient(client.app, base_url="http://127.0.0.1:8000")


def test_a_password_change_checks_the_current_one_and_ends_the_accounts_other_sessions(client, store):
    login(client, "therapist")
    laptop = _other(client)
    login(laptop, "therapist")
    r = client.put("/api/auth/me/password", json={"current_password": "wrong", "new_password": "a-new-secret"})
    assert r.status_code == 403 and "nothing was changed" in r.json()["detail"]
    assert laptop.get("/api/auth/me").status_code == 200
    r = client.put("/api/auth/me/password", json={"current_password": PASSWORD, "new_password": "short"})
    assert r.status_code == 422
    r = client.put("/api/auth/me/password", json={"current_password": PASSWORD, "new_password": "a-new-secret"})
    assert r.status_code == 200, r.text
    assert laptop.get("/api/auth/me").status_code == 401 and client.get("/api/auth/me").status_code == 200
    assert auth.authenticate(Accounts(store), "therapist", PASSWORD) is None
    assert auth.authenticate(Accounts(store), "therapist", "a-new-secret").name == "therapist"
    [entry] = [e for e in store.audit_entries(100) if e.action == "user.password"]
    assert entry.user_name == "therapist" and entry.new == {"name": "therapist", "password": "changed"}
    assert "a-new-secret" not in str(store.audit_entries(100))


def test_an_admin_changes_a_role_or_a_password_and_the_account_must_log_in_again(client, store):
    therapist = _other(client)
    login(therapist, "therapist")
    login(client, "admin")
    tid = Accounts(store).user_with_hash("therapist")[0].id
    r = client.put(f"/api/users/{tid}/role", json={"role": "viewer"})
    assert r.status_code == 200 and r.json()["role"] == "viewer"
    assert therapist.get("/api/auth/me").status_code == 401       # the old role's session is gone
    login(therapist, "therapist")
    assert therapist.get("/api/auth/me").json()["user"]["role"] == "viewer"
    assert therapist.post("/api/estop/reset").status_code == 403
    [entry] = [e for e in store.audit_entries(100) if e.action == "user.role"]
    assert (entry.old["role"], entry.new["role"], entry.user_name) == ("therapist", "viewer", "admin")
    admin_id = Accounts(store).user_with_hash("admin")[0].id
    assert client.put(f"/api/users/{admin_id}/role", json={"role": "viewer"}).status_code == 409
    assert client.put(f"/api/users/{tid}/role", json={"role": "boss"}).status_code == 422
    assert client.put("/api/users/9999/role", json={"role": "viewer"}).status_code == 404
    r = client.put(f"/api/users/{tid}/password", json={"password": "reset-by-admin"})
    assert r.status_code == 200 and therapist.get("/api/auth/me").status_code == 401
    assert auth.authenticate(Accounts(store), "therapist", "reset-by-admin") is not None
    assert client.get("/api/auth/me").status_code == 200
    viewer = _other(client)
    login(viewer, "viewer")
    assert viewer.put(f"/api/users/{tid}/role", json={"role": "admin"}).status_code == 403


def test_viewers_see_that_notes_exist_but_never_their_text(client):
    login(client, "therapist")
    subj = client.post("/api/subjects", json={"code": "N01", "height_m": 1.7, "mass_kg": 70,
                                              "prosthetic_side": "left", "amputation_level": "transfemoral",
                                              "notes": "history of falls"})
    assert subj.status_code == 201, subj.text
    sid = subj.json()["id"]
    assert client.put(f"/api/subjects/{sid}/notes", json={"text": "knee pain after stairs", "reason": "x"}).is_success
    viewer = _other(client)
    login(viewer, "viewer")
    from server.notes_policy import WITHHELD

    assert viewer.get(f"/api/subjects/{sid}").json()["notes"] == WITHHELD
    assert [s["notes"] for s in viewer.get("/api/subjects").json()] == [WITHHELD]
    entries = {e["action"]: e for e in viewer.get("/api/audit").json()}
    assert entries["subject.create"]["new"]["notes"] == WITHHELD and entries["subject.create"]["new"]["code"] == "N01"
    assert entries["subject.notes"]["old"] == WITHHELD and entries["subject.notes"]["new"] == WITHHELD
    body = viewer.get("/api/audit").text + viewer.get("/api/subjects").text
    assert "falls" not in body and "stairs" not in body
    assert client.get(f"/api/subjects/{sid}").json()["notes"] == "knee pain after stairs"     # the therapist reads it
    assert next(e for e in client.get("/api/audit").json() if e["action"] == "subject.notes")["old"] == \
        "history of falls"
