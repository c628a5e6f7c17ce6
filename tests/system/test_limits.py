"""Hostile and unlucky inputs against a real ``kneetune serve``: body size, nesting, text no record
may hold, If-Match, Host and Origin, proxy headers, the 3D view's websocket, login throttling.

Each answer must be a 4xx saying what to fix (never a 5xx), change nothing, and stay short
whatever the input. The server's memory is read from ``/proc/<pid>/status`` (VmRSS) around a
12 MB request and printed as JSON (a figure, not an assert on timing). The login tests are
last: they fill the loopback address's failure window.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.support.serve import PASSWORD, login, wait_controller

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def therapist(served):
    with httpx.Client(base_url=served.url, timeout=30) as c:
        login(c, "therapist")
        wait_controller(c)
        yield c


def _server_pid(served) -> int:
    for d in os.listdir("/proc"):
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes()
            ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == served.proc.pid and b"server.process" in cmd:
            return int(d)
    raise LookupError("no server process")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise LookupError("no VmRSS")


def _raw(port: int, head: str, body: bytes = b"") -> tuple[int, bytes]:
    """One HTTP/1.1 request with exactly these header bytes (latin-1), the status and body back."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(head.encode("latin-1") + b"\r\n" + body)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    status = int(data.split(b" ", 2)[1])
    return status, data.partition(b"\r\n\r\n")[2]


@contextlib.contextmanager
def _server_only(data_dir, cls):
    s = cls(data_dir)
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


def _gains(c) -> dict:
    return c.get("/api/gains").json()


def test_status_reports_the_data_disk_as_the_dashboard_expects(served, therapist):
    import shutil

    disk = therapist.get("/api/status").json()["disk"]
    assert set(disk) == {"free_bytes", "warn_below_bytes", "trial_min_bytes", "low"}
    assert (disk["warn_below_bytes"], disk["trial_min_bytes"]) == (2_000_000_000, 200_000_000)
    assert abs(disk["free_bytes"] - shutil.disk_usage(served.data_dir).free) < 50_000_000
    assert disk["low"] == (disk["free_bytes"] < disk["warn_below_bytes"])


# -- bodies ---------------------------------------------------------------------------------------

def test_a_12_mb_body_is_413_at_once_and_costs_the_server_no_memory(served, therapist):
    pid = _server_pid(served)
    before = _rss_mb(pid)
    p99_before = therapist.get("/api/status").json()["controller"]["period_err_p99_us"]
    big = b'{"schedule": {"state1": {"K": 1}}, "reason": "' + b"x" * 12_000_000 + b'"}'
    r = therapist.put("/api/gains", content=big, headers={"If-Match": "0", "Content-Type": "application/json"})
    assert r.status_code == 413 and len(r.content) < 1000 and "at most" in r.json()["detail"]
    declared = _rss_mb(pid)

    def chunks():   # no Content-Length: the limit is applied while reading
        for i in range(0, len(big), 1 << 16):
            yield big[i:i + (1 << 16)]

    r = therapist.put("/api/gains", content=chunks(), headers={"If-Match": "0", "Content-Type": "application/json"})
    assert r.status_code == 413
    after = _rss_mb(pid)
    anon = httpx.post(served.url + "/api/auth/login", timeout=30, content=b'{"username": "' + b"a" * 10_000_000
                      + b'", "password": "x"}', headers={"Content-Type": "application/json"})
    assert anon.status_code == 413
    rss = {"before": before, "after_12mb_declared": declared, "after_12mb_chunked": after,
           "after_10mb_login": _rss_mb(pid)}
    ctl = therapist.get("/api/status").json()["controller"]   # the last second: these requests
    print(json.dumps({"server_rss_mb": {k: round(v, 1) for k, v in rss.items()},
                      "growth_mb": round(rss["after_10mb_login"] - before, 1),
                      "loop_period_err_p99_us": {"before": p99_before, "last_second": ctl["period_err_p99_us"]}}))
    assert _rss_mb(pid) - before < 50


def test_errors_echo_only_a_short_prefix_of_a_large_value(therapist):
    v = _gains(therapist)["version"]
    r = therapist.put("/api/gains", headers={"If-Match": str(v)},
                      json={"schedule": {"state1": {"K": "k" * 900_000}}, "reason": "r"})
    assert r.status_code == 422 and len(r.content) < 2000, len(r.content)
    r = therapist.put("/api/gains", headers={"If-Match": str(v)}, json={"schedule": {}, "reason": "r" * 900_000})
    assert r.status_code == 422 and len(r.content) < 2000, len(r.content)
    assert _gains(therapist)["version"] == v


@pytest.mark.parametrize("depth", [33, 500, 900, 100_000])
def test_deep_nesting_is_422_signed_in_or_not(served, therapist, depth):
    deep = "[" * depth + "]" * depth
    v = _gains(therapist)["version"]
    r = therapist.put("/api/gains", headers={"If-Match": str(v), "Content-Type": "application/json"},
                      content=f'{{"schedule": {{"state1": {deep}}}}}')
    assert r.status_code == 422 and "levels deep" in r.text
    r = httpx.post(served.url + "/api/auth/login", content=f'{{"username": {deep}, "password": "x"}}',
                   headers={"Content-Type": "application/json"}, timeout=30)
    assert r.status_code == 422
    assert _gains(therapist)["version"] == v


@pytest.mark.parametrize("text", ["\\ud800", "a\\udfffb", "\\u0000", "note \\u202e gnp.exe", "\\u2066x"])
def test_text_no_record_may_hold_is_refused_naming_the_field(served, therapist, text):
    r = httpx.post(served.url + "/api/auth/login", content=f'{{"username": "{text}", "password": "{text}"}}',
                   headers={"Content-Type": "application/json"}, timeout=30)
    assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] in ("username", "password")
    body = f'{{"code": "S1", "height_m": 1.8, "mass_kg": 80, "prosthetic_side": "left", ' \
           f'"amputation_level": "transfemoral", "notes": "{text}"}}'
    r = therapist.post("/api/subjects", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"]["problems"][0]["field"] == "notes", r.text
    assert not [s for s in therapist.get("/api/subjects").json() if s["code"] == "S1"]


@pytest.mark.parametrize("tag", [b"\xb2", b"\xc2\xb2", b"\xd9\xa3", b"1\x00", b"99999999999999999999"])
def test_if_match_is_ascii_digits_only(served, therapist, tag):
    v = _gains(therapist)["version"]
    cookie = "; ".join(f"{k}={val}" for k, val in therapist.cookies.items())
    body = b'{"schedule": {"state1": {"K": 3}}}'
    head = (f"PUT /api/gains HTTP/1.1\r\nHost: 127.0.0.1:{served.port}\r\nCookie: {cookie}\r\n"
            f"X-CSRF-Token: {therapist.headers['X-CSRF-Token']}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\nConnection: close\r\nIf-Match: {tag.decode('latin-1')}\r\n")
    status, answer = _raw(served.port, head, body)
    assert status in (400, 422), (status, answer[:300])
    assert _gains(therapist)["version"] == v


ODD_JSON = [b'{"schedule": {"state1": {"K": ' + b"9" * 5000 + b'}}}', b'{"schedule": {"state1": {"K": 1e999}}}',
            b'{"schedule": {"state1": {"K": NaN}}}', b'{"schedule": {"\\ud800": 1}}', b'"\\udfff"', b'[]', b'null',
            b'{"schedule": {"state1": {"K": -0}}, "reason": "\\ud83d\\ude00 ok"}', b'{"schedule": {}, "x": {}}']


def test_no_json_the_parser_accepts_is_a_5xx(served, therapist):
    for body in ODD_JSON:
        v = _gains(therapist)["version"]
        r = therapist.put("/api/gains", content=body, headers={"If-Match": str(v), "Content-Type": "application/json"})
        assert 400 <= r.status_code < 500 or r.status_code == 200, (body[:60], r.status_code, r.text[:200])
        r = httpx.post(served.url + "/api/auth/login", content=body, headers={"Content-Type": "application/json"},
                       timeout=10)
        assert 400 <= r.status_code < 500, (body[:60], r.status_code, r.text[:200])


# -- hosts and origins ----------------------------------------------------------------------------

def test_a_rebound_host_name_reaches_nothing(served):
    for path in ("/", "/api/auth/setup"):
        r = httpx.get(served.url + path, headers={"Host": "evil.example"}, timeout=10)
        assert r.status_code == 421 and "--allowed-host" in r.text
    r = httpx.post(served.url + "/api/auth/login", headers={"Host": "evil.example", "Origin": "http://evil.example"},
                   json={"username": "therapist", "password": PASSWORD}, timeout=10)
    assert r.status_code == 421 and "kneetune_session" not in r.headers.get("set-cookie", "")
    with pytest.raises(InvalidStatus), connect(f"ws://127.0.0.1:{served.port}/api/stream", open_timeout=10,
                                               additional_headers={"Host": "evil.example"}):
        pass


def test_the_origin_must_be_the_dashboards_scheme_host_and_port(served):
    own = f"http://127.0.0.1:{served.port}"
    for origin, code in ((f"https://127.0.0.1:{served.port}", 403), (f"http://127.0.0.1:{served.port + 1}", 403),
                         ("http://evil.example", 403), (own, 200)):
        r = httpx.post(served.url + "/api/auth/login", headers={"Origin": origin},
                       json={"username": "viewer", "password": PASSWORD}, timeout=10)
        assert r.status_code == code, (origin, r.status_code, r.text)


def _viser_first_message(served, origin: str | None):
    import viser

    headers = {"Origin": origin} if origin else {}
    with connect(f"ws://127.0.0.1:{served.viser_port}", additional_headers=headers, open_timeout=10,
                 subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        try:
            return ws.recv(timeout=10)
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd else None


def test_the_3d_view_talks_only_to_its_own_and_the_dashboards_origin(served, therapist):
    url = therapist.get("/api/view").json()["url"]
    assert url and url.startswith(f"http://127.0.0.1:{served.viser_port}/")
    assert _viser_first_message(served, "http://evil.example") == 1008
    assert _viser_first_message(served, f"http://localhost.evil.example:{served.viser_port}") == 1008
    assert isinstance(_viser_first_message(served, f"http://127.0.0.1:{served.viser_port}"), bytes)


def test_the_3d_view_never_opens_a_share_tunnel(tmp_path):
    from types import SimpleNamespace

    from viser import _messages

    from server import viser_scene
    from server.settings import Settings
    from server.telemetry import Telemetry
    from tests.support.serve import free_port

    settings = Settings(port=free_port(), viser_port=free_port(), data_dir=tmp_path, shm_name=None)
    app = SimpleNamespace(state=SimpleNamespace(settings=settings, telemetry=Telemetry(settings)))
    scene = viser_scene.start_for(app)
    try:
        assert _messages.ShareUrlRequest not in scene.server._websock_server._incoming_handlers
        assert scene.server.request_share_url() is None
    finally:
        scene.stop()


def test_x_forwarded_headers_are_not_believed_without_a_named_proxy(served):
    # believed, X-Forwarded-Proto would make this an https request and the https Origin its own
    r = httpx.post(served.url + "/api/auth/login", json={"username": "viewer", "password": PASSWORD}, timeout=10,
                   headers={"X-Forwarded-Proto": "https", "Origin": f"https://127.0.0.1:{served.port}"})
    assert r.status_code == 403 and "secure" not in r.headers.get("set-cookie", "").lower()


def test_a_proxy_named_by_forwarded_allow_ips_is_believed(tmp_path, monkeypatch):
    from tests.support.serve import ServerOnly

    monkeypatch.setenv("KNEETUNE_FORWARDED_ALLOW_IPS", "127.0.0.1")   # what --forwarded-allow-ips sets
    with _server_only(tmp_path, ServerOnly) as s:
        r = httpx.post(s.url + "/api/auth/login", json={"username": "viewer", "password": PASSWORD}, timeout=10,
                       headers={"X-Forwarded-Proto": "https", "Origin": f"https://127.0.0.1:{s.port}"})
        assert r.status_code == 200 and "secure" in r.headers.get("set-cookie", "").lower()


# -- login throttling (last: fills the loopback address's window) ---------------------------------

def test_strangers_cannot_lock_out_a_browser_that_logged_in_before(own_server):
    known = httpx.Client(base_url=own_server.url, timeout=15)
    assert known.post("/api/auth/login", json={"username": "admin", "password": PASSWORD}).status_code == 200
    assert "kneetune_device" in known.cookies
    with httpx.Client(base_url=own_server.url, timeout=15) as stranger:
        # five names, five forged addresses: one real address, so its window fills
        codes = [stranger.post("/api/auth/login", headers={"X-Forwarded-For": f"10.0.0.{i}"},
                               json={"username": f"nobody{i}", "password": "guess"}).status_code for i in range(5)]
        assert codes == [401] * 5
        r = stranger.post("/api/auth/login", headers={"X-Forwarded-For": "10.9.9.9"},
                          json={"username": "nobody9", "password": "guess"})
        assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0
        # and the account's own window, from anywhere
        for _ in range(5):
            stranger.post("/api/auth/login", json={"username": "admin", "password": "guess"})
        assert stranger.post("/api/auth/login", json={"username": "admin", "password": PASSWORD}).status_code == 429
    # the admin's own browser still gets in with the right password
    r = known.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    assert r.status_code == 200, r.text
    # a forged device cookie is a stranger
    forged = {"kneetune_device": "AAAAAAAAAAAA.BBBBBBBBBBBBBBBBBBBBBBBB"}
    with httpx.Client(base_url=own_server.url, timeout=15, cookies=forged) as f:
        assert f.post("/api/auth/login", json={"username": "admin", "password": PASSWORD}).status_code == 429
    # the known browser's own failures are counted against it alone
    codes = [known.post("/api/auth/login", json={"username": "admin", "password": "typo"}).status_code
             for _ in range(6)]
    assert codes[:5] == [401] * 5 and codes[5] == 429
    known.close()
