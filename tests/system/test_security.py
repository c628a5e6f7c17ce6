"""Security review, as tests against a real ``kneetune serve`` (uvicorn on a free loopback port, SQLite).

Every route of the served OpenAPI is probed, so a route added later without a login or a role
check fails here. Covered: authentication on every route and the telemetry websocket; roles;
CSRF (token and Origin); session expiry, logout and account removal; the login rate limit;
path traversal on the static files and every download/export; where the 3D view listens;
secrets in logs, responses and the store; the audit log not editable through the API.

The login rate limit counts failures per client address too, and every request here comes from
127.0.0.1: its test has a server of its own (`own_server`), which it locks out for a minute.
"""

from __future__ import annotations

import json
import re
import secrets
import socket
import time

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.accounts import ROLES, Accounts
from sessions.store import open_store
from tests.support.serve import PASSWORD

pytestmark = pytest.mark.slow

#: Routes anyone may call: the login page's API. Everything else needs a session.
PUBLIC = {("POST", "/api/auth/login"), ("GET", "/api/auth/setup"), ("POST", "/api/auth/setup")}
#: GET routes that hand out patient data files or reports: therapist and up (a viewer only watches).
DOWNLOAD = re.compile(r"/export\.|/report|/archive\.zip|^/api/reports/|^/api/archives/")
EVIL_ORIGIN = "http://evil.example"


def required_role(method: str, path: str) -> str | None:
    """The lowest role that may call a route (None: public)."""
    if (method, path) in PUBLIC:
        return None
    if path.startswith("/api/users"):
        return "admin"
    if method == "GET":
        return "therapist" if DOWNLOAD.search(path) else "viewer"
    # anyone watching may stop the knee, and change their own language and password
    if path in ("/api/auth/logout", "/api/auth/me/language", "/api/auth/me/password", "/api/estop"):
        return "viewer"
    return "therapist"


@pytest.fixture(scope="module")
def routes(served) -> list[tuple[str, str, bool]]:
    """(method, path with ids filled in, has a request body) for every operation of the OpenAPI."""
    schema = httpx.get(served.url + "/openapi.json", timeout=10).json()
    out = []
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            out.append((method.upper(), re.sub(r"\{[^}]+\}", "1", path), "requestBody" in op))
    assert len(out) >= 15
    return out


class Login:
    """A logged-in httpx client with its CSRF token (not sent unless asked)."""

    def __init__(self, served, name: str):
        self.client = httpx.Client(base_url=served.url, timeout=15)
        r = self.client.post("/api/auth/login", json={"username": name, "password": PASSWORD})
        r.raise_for_status()
        self.csrf = r.json()["csrf_token"]
        self.set_cookie = r.headers["set-cookie"]
        self.token = self.client.cookies["kneetune_session"]

    def request(self, method: str, path: str, *, csrf: str | None = "ok", **kw) -> httpx.Response:
        headers = dict(kw.pop("headers", {}))
        if csrf is not None:
            headers["X-CSRF-Token"] = self.csrf if csrf == "ok" else csrf
        return self.client.request(method, path, headers=headers, **kw)

    def close(self) -> None:
        self.client.close()


@pytest.fixture(scope="module")
def users(served):
    logins = {role: Login(served, role) for role in ROLES}
    yield logins
    for c in logins.values():
        c.close()


def _ws_close_code(served, cookie: str | None, origin: str | None = None) -> int | None:
    headers = {}
    if cookie:
        headers["Cookie"] = f"kneetune_session={cookie}"
    if origin:
        headers["Origin"] = origin
    with connect(f"ws://127.0.0.1:{served.port}/api/stream", additional_headers=headers, open_timeout=10) as ws:
        try:
            ws.recv(timeout=10)
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd else None
    return None


# -- authentication ----------------------------------------------------------------------------

def test_every_route_but_the_login_api_refuses_anonymous_callers(served, routes):
    with httpx.Client(base_url=served.url, timeout=15) as c:
        for method, path, _ in routes:
            if required_role(method, path) is None:
                continue
            r = c.request(method, path, json={})
            assert r.status_code == 401, (method, path, r.status_code, r.text[:200])


def test_the_websocket_refuses_anonymous_and_foreign_origins(served, users):
    assert _ws_close_code(served, None) == 4401
    assert _ws_close_code(served, "not-a-session-token") == 4401
    assert _ws_close_code(served, users["viewer"].token, origin=EVIL_ORIGIN) == 4403
    with connect(f"ws://127.0.0.1:{served.port}/api/stream", open_timeout=10,
                 additional_headers={"Cookie": f"kneetune_session={users['viewer'].token}"}) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "telemetry"   # a viewer may watch


def test_static_ui_is_public_but_holds_no_data(served):
    with httpx.Client(base_url=served.url, timeout=15) as c:
        r = c.get("/")
        assert r.status_code == 200 and "<html" in r.text.lower()
        assert c.get("/api/does-not-exist").status_code in (401, 404)


# -- roles -------------------------------------------------------------------------------------

def test_every_route_refuses_roles_below_its_own(routes, users):
    rank = {r: i for i, r in enumerate(ROLES)}
    checked = 0
    for method, path, _ in routes:
        need = required_role(method, path)
        if need is None:
            continue
        for role in ROLES:
            if rank[role] >= rank[need]:
                continue
            r = users[role].request(method, path, json={})
            assert r.status_code == 403 and "role" in r.text, (role, method, path, r.status_code, r.text[:200])
            checked += 1
    assert checked >= 10


def test_the_lowest_allowed_role_gets_past_the_access_checks(routes, users):
    for method, path, has_body in routes:
        need = required_role(method, path)
        if need is None or (method != "GET" and not has_body):
            continue   # a body-less change (e-stop, close, delete) would act: covered by the API tests
        r = users[need].request(method, path, content=b"[not json" if has_body else None,
                                headers={"Content-Type": "application/json"} if has_body else {})
        assert r.status_code not in (401, 403), (need, method, path, r.status_code, r.text[:200])
        assert r.status_code < 500, (need, method, path, r.status_code, r.text[:200])


def test_a_viewer_cannot_change_gains_and_nothing_is_audited(users):
    v = users["viewer"]
    g = v.request("GET", "/api/gains").json()
    n_audit = len(users["admin"].request("GET", "/api/audit", params={"limit": 1000}).json())
    r = v.request("PUT", "/api/gains", headers={"If-Match": str(g["version"])},
                  json={"schedule": {"state1": {"K": 2.0}}})
    assert r.status_code == 403
    assert v.request("GET", "/api/gains").json() == g
    assert len(users["admin"].request("GET", "/api/audit", params={"limit": 1000}).json()) == n_audit


# -- CSRF --------------------------------------------------------------------------------------

def test_every_change_needs_the_csrf_token_and_the_own_origin(routes, users):
    t = users["admin"]
    n = 0
    for method, path, _ in routes:
        if method == "GET" or required_role(method, path) is None:
            continue
        r = t.request(method, path, csrf=None, json={})
        assert r.status_code == 403 and "X-CSRF-Token" in r.text, (method, path, r.status_code, r.text[:200])
        r = t.request(method, path, csrf=secrets.token_urlsafe(24), json={})
        assert r.status_code == 403 and "X-CSRF-Token" in r.text, (method, path, r.status_code)
        r = t.request(method, path, json={}, headers={"Origin": EVIL_ORIGIN})
        assert r.status_code == 403 and "origin" in r.text, (method, path, r.status_code)
        n += 1
    assert n >= 8


def test_login_and_setup_refuse_a_foreign_origin(served):
    with httpx.Client(base_url=served.url, timeout=15, headers={"Origin": EVIL_ORIGIN}) as c:
        r = c.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD})
        assert r.status_code == 403 and "kneetune_session" not in r.headers.get("set-cookie", "")
        assert c.post("/api/auth/setup", json={"username": "x", "password": "y" * 10,
                                               "token": "z"}).status_code == 403


def test_the_session_cookie_is_httponly_strict_and_bounded(users):
    cookie = users["therapist"].set_cookie.lower()
    assert "httponly" in cookie and "samesite=strict" in cookie and "path=/" in cookie
    max_age = int(re.search(r"max-age=(\d+)", cookie).group(1))
    assert 0 < max_age <= 24 * 3600


# -- sessions ----------------------------------------------------------------------------------

def _store_session(served, name: str, ttl_s: float) -> str:
    store = open_store(served.data_dir)
    try:
        accounts = Accounts(store)
        user = accounts.user_with_hash(name)[0]
        token = secrets.token_urlsafe(32)
        accounts.add_login_session(token, user.id, secrets.token_urlsafe(24), ttl_s)
        return token
    finally:
        store.close()


def test_an_expired_session_is_refused_on_the_api_and_the_websocket(served):
    dead = _store_session(served, "therapist", -1.0)
    short = _store_session(served, "therapist", 1.0)
    with httpx.Client(base_url=served.url, timeout=15) as c:
        assert c.get("/api/auth/me", headers={"Cookie": f"kneetune_session={dead}"}).status_code == 401
        assert c.get("/api/auth/me", headers={"Cookie": f"kneetune_session={short}"}).status_code == 200
        time.sleep(1.2)
        assert c.get("/api/auth/me", headers={"Cookie": f"kneetune_session={short}"}).status_code == 401
    assert _ws_close_code(served, dead) == 4401


def test_logout_ends_the_session_on_the_server(served):
    u = Login(served, "therapist")
    try:
        assert u.request("POST", "/api/auth/logout").status_code == 200
        with httpx.Client(base_url=served.url, timeout=15) as c:   # the old cookie, replayed
            assert c.get("/api/auth/me", headers={"Cookie": f"kneetune_session={u.token}"}).status_code == 401
        assert _ws_close_code(served, u.token) == 4401
    finally:
        u.close()


def test_an_open_stream_ends_when_its_session_ends(served):
    u = Login(served, "viewer")
    try:
        with connect(f"ws://127.0.0.1:{served.port}/api/stream", open_timeout=10,
                     additional_headers={"Cookie": f"kneetune_session={u.token}"}) as ws:
            ws.recv(timeout=10)
            assert u.request("POST", "/api/auth/logout").status_code == 200
            deadline = time.monotonic() + 30
            code = None
            try:
                while time.monotonic() < deadline:
                    ws.recv(timeout=10)
            except ConnectionClosed as exc:
                code = exc.rcvd.code if exc.rcvd else None
            assert code == 4401, "the stream went on after logout"
    finally:
        u.close()


def test_a_removed_account_loses_its_sessions(served, users):
    admin = users["admin"]
    r = admin.request("POST", "/api/users", json={"name": "temp-viewer", "role": "viewer", "password": PASSWORD})
    assert r.status_code == 201
    uid = r.json()["id"]
    temp = Login(served, "temp-viewer")
    try:
        assert temp.request("GET", "/api/status").status_code == 200
        assert admin.request("DELETE", f"/api/users/{uid}").status_code == 200
        assert temp.request("GET", "/api/status").status_code == 401
    finally:
        temp.close()


# -- path traversal ----------------------------------------------------------------------------

def _raw_get(port: int, target: str, cookie: str | None = None) -> tuple[int, bytes]:
    """GET exactly ``target`` (no client-side normalisation of dots or escapes)."""
    extra = f"Cookie: kneetune_session={cookie}\r\n" if cookie else ""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(f"GET {target} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{extra}Connection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


TRAVERSALS = ("../../../../etc/passwd", "..%2f..%2f..%2f..%2fetc%2fpasswd", "%2e%2e/%2e%2e/%2e%2e/etc/passwd",
              "....//....//etc/passwd", "..\\..\\..\\etc\\passwd", "%252e%252e%252fetc%252fpasswd",
              "../server/auth.py", "..%2fserver%2fauth.py", "%2e%2e/sessions/store.py", "/etc/passwd")


def test_static_files_do_not_escape_the_web_directory(served):
    for t in TRAVERSALS:
        for prefix in ("/", "/vendor/", "/vendor/uplot/"):
            status, body = _raw_get(served.port, prefix + t)
            assert b"root:" not in body and b"argon2" not in body and b"sqlite3" not in body, (prefix + t, status)
            assert status in (400, 404), (prefix + t, status)


def test_downloads_and_exports_take_no_paths(served, routes, users):
    downloads = [p for m, p, _ in routes if m == "GET" and DOWNLOAD.search(p)]
    assert len(downloads) >= 4, downloads
    t = users["therapist"]
    for path in downloads:
        for bad in TRAVERSALS:
            target = path.replace("/1/", f"/{bad}/", 1) if "/1/" in path else path.replace("/1", f"/{bad}", 1)
            status, body = _raw_get(served.port, target, t.token)
            assert status in (400, 404, 422), (target, status, body[:200])
            assert b"root:" not in body and b"argon2" not in body


# -- the 3D view -------------------------------------------------------------------------------

def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(name) as f:
            next(f)
            for line in f:
                parts = line.split()
                addr, p = parts[1].rsplit(":", 1)
                if int(p, 16) == port and parts[3] == "0A":   # LISTEN
                    out.append(addr)
    return out


def test_the_3d_view_listens_on_loopback_and_is_announced_to_viewers(served, users):
    v = users["viewer"].request("GET", "/api/view").json()
    assert v["available"]
    port = int(re.search(r":(\d+)/", v["url"]).group(1))
    addrs = _listening(port)
    assert addrs and all(a in ("0100007F", "00000000000000000000000001000000") for a in addrs), addrs


# -- secrets -----------------------------------------------------------------------------------

def test_no_password_hash_or_token_leaves_through_the_api(users):
    admin = users["admin"]
    r = admin.request("GET", "/api/users")
    assert r.status_code == 200 and "argon2" not in r.text and "password" not in r.text
    audit = admin.request("GET", "/api/audit", params={"limit": 1000}).text
    assert PASSWORD not in audit and "argon2" not in audit
    for u in users.values():
        assert u.token not in audit
    me = users["viewer"].request("GET", "/api/auth/me").json()
    assert set(me) == {"user", "csrf_token"} and "kneetune_session" not in json.dumps(me)


def test_the_store_keeps_no_session_token_or_password(served, users):
    raw = b"".join(p.read_bytes() for p in served.data_dir.glob("kneetune.sqlite3*"))
    assert PASSWORD.encode() not in raw
    for u in users.values():
        assert u.token.encode() not in raw


def test_the_log_holds_no_secret(served, users):
    log = served.log()
    assert PASSWORD not in log
    for u in users.values():
        assert u.token not in log and u.csrf not in log
    assert "argon2" not in log


# -- the audit log -----------------------------------------------------------------------------

def test_the_audit_log_cannot_be_edited_through_the_api(served, routes, users):
    admin = users["admin"]
    before = admin.request("GET", "/api/audit", params={"limit": 1000}).json()
    assert before, "the fixtures' changes should have left entries"
    audit_ops = {m for m, p, _ in routes if p.startswith("/api/audit")}
    assert audit_ops == {"GET"}, audit_ops
    first = before[-1]["id"]
    for method in ("POST", "PUT", "PATCH", "DELETE"):
        for path in ("/api/audit", f"/api/audit/{first}", "/api/audit/1"):
            r = admin.request(method, path, json={"reason": "rewritten", "applied": False})
            assert r.status_code in (404, 405), (method, path, r.status_code)
    after = admin.request("GET", "/api/audit", params={"limit": 1000}).json()
    assert after[-len(before):] == before


# -- login rate limit (on a server of its own: it locks 127.0.0.1 out of it for a minute) -------

def test_login_rate_limit_after_five_failures_even_with_the_right_password(own_server):
    with httpx.Client(base_url=own_server.url, timeout=15) as c:
        codes = [c.post("/api/auth/login", json={"username": "therapist", "password": "wrong password"}).status_code
                 for _ in range(5)]
        assert codes == [401] * 5
        r = c.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD})
        assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0
        assert "kneetune_session" not in r.headers.get("set-cookie", "")
        # another name from the same address is limited too (per-address window)
        assert c.post("/api/auth/login", json={"username": "admin", "password": "x"}).status_code == 429


def test_the_3d_view_stays_on_loopback_when_the_dashboard_listens_on_all_interfaces(tmp_path):
    # viser has no login: a dashboard opened to the clinic network (--host 0.0.0.0) must not
    # take the 3D view along unless --viser-host says so (docs/safety.md)
    from types import SimpleNamespace

    from server import viser_scene
    from server.settings import Settings
    from server.telemetry import Telemetry
    from tests.support.serve import free_port

    settings = Settings(host="0.0.0.0", port=free_port(), viser_port=free_port(), data_dir=tmp_path, shm_name=None)
    assert settings.viser_host == "127.0.0.1"
    app = SimpleNamespace(state=SimpleNamespace(settings=settings, telemetry=Telemetry(settings)))
    scene = viser_scene.start_for(app)
    try:
        assert scene is not None
        addrs = _listening(scene.port)
        assert addrs and all(a in ("0100007F", "00000000000000000000000001000000") for a in addrs), addrs
    finally:
        scene.stop()
