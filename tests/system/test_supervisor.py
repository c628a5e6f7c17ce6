"""``kneetune serve`` for real: processes, uvicorn, shared memory, signals."""

from __future__ import annotations

import glob
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from controller.runtime.ipc import RingReader, Segment
from tests.support.procs import alive, children, proc_stat

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _group(pgid: int) -> list[int]:
    return [int(d[6:]) for d in glob.glob("/proc/[0-9]*")
            if (st := proc_stat(int(d[6:]))) is not None and int(st[2]) == pgid and st[0] != "Z"]


def _child(sup: int, module: str) -> int | None:
    return next((p for p, cmd in children(sup).items() if f"-m {module}" in cmd), None)


USER, PASSWORD = "watcher", "correct horse battery"


def _login(port: int) -> str | None:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api/auth/login", method="POST",
                                 data=json.dumps({"username": USER, "password": PASSWORD}).encode(),
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.headers["Set-Cookie"].split(";")[0]
    except OSError:
        return None


def _status(port: int, cookie: str) -> dict | None:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api/status", headers={"Cookie": cookie})
    try:
        with urllib.request.urlopen(req, timeout=2) as r:
            return json.loads(r.read())
    except OSError:
        return None


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


class Serve:
    """One ``kneetune serve`` run in its own process group (as a terminal would start it)."""

    def __init__(self, tmp_path: Path):
        self.port = _free_port()
        self.out = tmp_path / "stdout"
        self.err = tmp_path / "stderr"
        env = {**os.environ, "PYTHONPATH": ROOT}
        env.pop("KNEETUNE_PLANT_FACTORY", None)
        data = str(tmp_path / "data")
        subprocess.run([sys.executable, "-m", "server.cli", "user", "add", USER, "--role", "viewer",
                        "--data-dir", data], input=PASSWORD + "\n", text=True, env=env, check=True,
                       capture_output=True, timeout=60)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port),
             "--viser-port", str(_free_port()), "--data-dir", data],
            stdout=self.out.open("w"), stderr=self.err.open("w"), stdin=subprocess.DEVNULL,
            env=env, start_new_session=True)
        self.pid = self.proc.pid
        _wait(lambda: "dashboard at" in self.out.read_text() or self.proc.poll() is not None, 90,
              "the dashboard URL")
        assert self.proc.poll() is None, self.err.read_text()
        assert f"http://127.0.0.1:{self.port}/" in self.out.read_text()
        self.controller = _child(self.pid, "controller.runtime.process")
        self.server = _child(self.pid, "server.process")
        assert self.controller and self.server
        names = glob.glob(f"/dev/shm/kneetune-{self.pid}-*")
        assert len(names) == 1
        self.shm = os.path.basename(names[0])
        self.cookie = _login(self.port)
        assert self.cookie

    def status(self) -> dict | None:
        return _status(self.port, self.cookie)

    def ticks(self) -> int:
        seg = Segment.attach(self.shm)
        try:
            return RingReader(seg).counters()["ticks"]
        finally:
            seg.close()

    def assert_clean_exit(self, expected_code: int) -> None:
        code = self.proc.wait(timeout=30)
        assert code == expected_code, self.err.read_text()
        assert not glob.glob(f"/dev/shm/kneetune-{self.pid}-*"), "shared memory leaked"
        _wait(lambda: not alive(self.controller) and not alive(self.server) and not _group(self.pid),
              10, "every process of the run to end")

    def kill_all(self) -> None:
        for pid in (self.server, self.controller, self.pid):
            if pid and alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def serve(tmp_path):
    s = Serve(tmp_path)
    yield s
    s.kill_all()


def test_server_killed_loop_keeps_running_and_server_is_restarted_then_sigterm_cleans_up(serve):
    """Also: a hung loop (SIGSTOP) is reported while its process lives."""
    st = serve.status()
    ctl = st["controller"]
    assert ctl["running"] is True and ctl["plant"] == "sim" and ctl["state"] in (1, 2, 3, 4)
    assert ctl["pid"] == serve.controller and ctl["loop_hz"] > 0 and ctl["overruns"] >= 0
    assert set(st["safety"]) >= {"estop", "events", "mode"}

    os.kill(serve.server, signal.SIGKILL)
    before = serve.ticks()
    time.sleep(0.5)
    assert serve.ticks() > before + 100          # the loop did not notice
    assert alive(serve.controller)
    new_server = _wait(lambda: (p := _child(serve.pid, "server.process")) and p != serve.server and p,
                       30, "a new server process")
    st = _wait(lambda: serve.status(), 30, "the restarted server")
    assert st["controller"]["running"] is True
    assert st["controller"]["pid"] == serve.controller   # same controller, never restarted
    assert "restarting the server" in serve.err.read_text()
    serve.server = new_server

    os.kill(serve.controller, signal.SIGSTOP)    # a loop that hangs, process alive
    try:
        _wait(lambda: "has not ticked" in serve.err.read_text(), 15, "the stall warning")
    finally:
        os.kill(serve.controller, signal.SIGCONT)
    _wait(lambda: "ticks again" in serve.err.read_text(), 15, "the loop to tick again")

    os.kill(serve.pid, signal.SIGTERM)
    serve.assert_clean_exit(0)


def test_dead_controller_is_reported_not_restarted_and_ctrl_c_cleans_up(serve):
    os.kill(serve.controller, signal.SIGKILL)
    st = _wait(lambda: (s := serve.status()) and s["controller"]["lifecycle"] == "died" and s, 15,
               "the server to report the dead controller")
    assert st["controller"]["running"] is False
    assert "THE CONTROLLER STOPPED (killed by SIGKILL)" in serve.err.read_text()
    time.sleep(1.0)
    assert _child(serve.pid, "controller.runtime.process") is None   # not silently restarted
    assert alive(serve.server)

    os.killpg(serve.pid, signal.SIGINT)   # what Ctrl-C in the terminal does
    serve.assert_clean_exit(1)


def test_killed_supervisor_takes_its_children_and_segment_with_it(serve):
    os.kill(serve.pid, signal.SIGKILL)
    serve.proc.wait(timeout=10)
    # the children asked for SIGTERM on their parent's death; the resource tracker unlinks
    _wait(lambda: not alive(serve.controller) and not alive(serve.server), 20, "the children to end")
    _wait(lambda: not glob.glob(f"/dev/shm/kneetune-{serve.pid}-*"), 20, "the segment to be removed")


def test_controller_that_cannot_start_is_reported_and_nothing_is_left(tmp_path):
    env = {**os.environ, "PYTHONPATH": ROOT, "KNEETUNE_PLANT_FACTORY": "controller.nonexistent:Plant"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(_free_port()),
         "--data-dir", str(tmp_path / "data")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 1
    assert "the controller could not start: ModuleNotFoundError" in err
    assert "dashboard at" not in out
    assert not glob.glob(f"/dev/shm/kneetune-{proc.pid}-*")
    # the resource tracker of the dead controller may take a moment to exit after the supervisor
    _wait(lambda: not children(proc.pid) and not _group(proc.pid), 10, "the process group to be empty")


def test_the_server_keeps_its_log_in_the_data_directory(tmp_path):
    """One file, rotated (`controller.logs`), with greppable start lines; the one-time setup link stays on the
    console only (it would open the first admin account to anyone who reads the file)."""
    from tests.support.serve import ServerOnly

    s = ServerOnly(tmp_path, users=False)      # no account yet: the server prints a setup link
    try:
        s.wait_ready()
        log = tmp_path / "kneetune.log"
        _wait(lambda: log.exists() and "event=start process=server" in log.read_text(), 15, "the server's log file")
        assert f"pid={s.proc.pid}" in log.read_text()
        _wait(lambda: "#setup=" in s.log(), 15, "the setup link on the console")
        assert "#setup=" not in log.read_text()
    finally:
        s.stop()
