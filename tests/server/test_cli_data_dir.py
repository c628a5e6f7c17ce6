"""`kneetune user add` and `kneetune serve` agree on the data directory, and a mismatch is refused or reported;
`kneetune serve` prints the 3D view's address in its own banner."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import time
import types
import urllib.request
from pathlib import Path

import pytest

from server import instances, users_cli
from server.accounts import Accounts
from sessions.store import DB_FILENAME, open_store
from tests.support.serve import Served

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def runtime(tmp_path, monkeypatch):
    d = tmp_path / "run"
    monkeypatch.setenv("KNEETUNE_RUNTIME_DIR", str(d))
    monkeypatch.delenv("KNEETUNE_DATA_DIR", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))   # the default data directory, here
    return d


def _pretend_server(runtime: Path, data_dir: Path, pid: int | None = None) -> Path:
    runtime.mkdir(parents=True, exist_ok=True)
    pid = pid or os.getpid()
    f = runtime / f"serve-{pid}.json"
    f.write_text(json.dumps({"pid": pid, "data_dir": str(data_dir.resolve()), "dashboard": "http://127.0.0.1:9/",
                             "view": None}))
    return f


def _args(data_dir=None, name="carla"):
    return types.SimpleNamespace(name=name, role="viewer", data_dir=None if data_dir is None else str(data_dir))


def test_without_a_data_dir_user_add_refuses_when_the_running_server_uses_another(runtime, tmp_path, monkeypatch,
                                                                                   capsys):
    served_dir = tmp_path / "clinic"
    _pretend_server(runtime, served_dir)
    monkeypatch.setattr(instances, "_alive", lambda pid: pid == os.getpid())
    monkeypatch.setattr(sys, "stdin", io.StringIO("a long password\n"))
    assert users_cli.add(_args()) == 2
    err = capsys.readouterr().err
    assert "nothing was created" in err and f"--data-dir {served_dir.resolve()}" in err
    assert not (tmp_path / "xdg" / "kneetune" / DB_FILENAME).exists()            # the default was not touched
    # named: written where asked, with the server's directory confirmed
    monkeypatch.setattr(sys, "stdin", io.StringIO("a long password\n"))
    assert users_cli.add(_args(served_dir)) == 0
    out = capsys.readouterr().out
    assert "the data directory of the server at http://127.0.0.1:9/" in out
    assert [u.name for u in Accounts(open_store(served_dir)).users()] == ["carla"]
    # named but not the server's: created, with a note saying the server will not see it
    monkeypatch.setattr(sys, "stdin", io.StringIO("a long password\n"))
    assert users_cli.add(_args(tmp_path / "elsewhere")) == 0
    assert "will not see an account" in capsys.readouterr().err


def test_a_stale_server_file_is_ignored_and_removed(runtime, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    f = _pretend_server(runtime, tmp_path / "gone", pid=dead.pid)
    assert instances.running() == [] and not f.exists()


@pytest.mark.slow
def test_serve_announces_its_data_dir_and_3d_view_and_user_add_follows_it(runtime, tmp_path):
    data = tmp_path / "clinic"
    data.mkdir()
    served = Served(data)
    try:
        served.wait_ready()
        log = served.log()
        assert f"3D view at http://127.0.0.1:{served.viser_port}/" in log
        assert f"data directory {data.resolve()}" in log
        [s] = instances.running()
        assert s["data_dir"] == str(data.resolve()) and s["view"] == f"http://127.0.0.1:{served.viser_port}/"
        env = {k: v for k, v in os.environ.items() if k != "KNEETUNE_DATA_DIR"}
        env["PYTHONPATH"] = str(ROOT)

        def user_add(*extra):
            return subprocess.run([sys.executable, "-m", "server.cli", "user", "add", "dora", "--role", "viewer",
                                   *extra], input="a long password\n", capture_output=True, text=True, env=env,
                                  cwd=ROOT, timeout=60)

        r = user_add()
        assert r.returncode == 2 and f"--data-dir {data.resolve()}" in r.stderr
        r = user_add("--data-dir", str(data))
        assert r.returncode == 0, r.stderr
        body = json.dumps({"username": "dora", "password": "a long password"}).encode()
        req = urllib.request.Request(served.url + "/api/auth/login", data=body, method="POST",
                                     headers={"Content-Type": "application/json", "Origin": served.url})
        with urllib.request.urlopen(req, timeout=60) as resp:     # the running server sees the account at once
            assert resp.status == 200
    finally:
        served.stop()
    deadline = time.monotonic() + 60
    while instances.running() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert instances.running() == [] and not any(re.match(r"serve-\d+", p.name) for p in runtime.iterdir())


def test_a_dashboard_that_did_not_start_on_a_full_disk_says_the_disk_not_the_port(tmp_path):
    from server.supervisor import Supervisor
    from tests.support.disk import fill, small_tmpfs

    free = Supervisor("sim", None, "127.0.0.1", 8123, 8124, tmp_path)
    assert "is the port in use?" in free._why_no_dashboard()
    with small_tmpfs(tmp_path, "1m") as mnt:
        fill(mnt / "filler")
        why = Supervisor("sim", None, "127.0.0.1", 8123, 8124, mnt / "data")._why_no_dashboard()
    assert "is full" in why and "Free space on it" in why and "port" not in why


def test_a_port_taken_before_the_test_server_bound_it_is_replaced(tmp_path, monkeypatch):
    """Two test workers each ask for a free port; one may take the other's before it binds: start again."""
    import socket

    from tests.support import serve

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    ports = iter([taken.getsockname()[1]])
    real = serve.free_port
    monkeypatch.setattr(serve, "free_port", lambda: next(ports, None) or real())
    s = serve.ServerOnly(tmp_path)
    try:
        s.wait_ready()
        assert s.port != taken.getsockname()[1]
        assert urllib.request.urlopen(s.url + "/api/auth/setup", timeout=5).status == 200
    finally:
        s.stop()
        taken.close()
