"""A real `kneetune serve` (controller on the simulator, uvicorn, viser) for API and browser tests."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from server.accounts import ROLES, Accounts
from server.auth import hash_password
from sessions.store import open_store

ROOT = Path(__file__).resolve().parents[2]
PASSWORD = "correct horse battery"


#: What a server prints when the free port it was given was taken before it bound it (another test
#: worker's server can take it between `free_port` and the bind)
PORT_TAKEN = ("is the port in use", "address already in use")


def free_port() -> int:
    """A TCP port nobody listens on right now (loopback)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serving(data_dir: Path, **kwargs):
    """A ready `Served` for the ``with`` block (module fixtures), stopped afterwards."""
    s = Served(data_dir, **kwargs)
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


class Served:
    """One running ``kneetune serve`` on free loopback ports with a temporary data directory.

    Accounts ``viewer``, ``therapist``, ``admin`` (password `PASSWORD`) exist unless
    ``users=False``. The log (stdout and stderr) is in ``log_path``; ``args`` are more options
    of ``kneetune serve`` (e.g. ``("--sim-plant", "replay")``).
    """

    LOG_NAME = "serve.log"

    def __init__(self, data_dir: Path, users: bool = True, args: tuple[str, ...] = ()):
        self.data_dir = data_dir
        if users:
            store = open_store(data_dir)
            h = hash_password(PASSWORD)
            accounts = Accounts(store)
            for role in ROLES:
                accounts.add_user(role, role, h)
            store.close()
        self.args = args
        self.log_path = data_dir / self.LOG_NAME
        self._retries = 2
        self._start()

    def _start(self) -> None:
        self.port = free_port()
        self.viser_port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        env.pop("KNEETUNE_PLANT_FACTORY", None)  # the default `--sim` plant
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port), "--viser-port",
             str(self.viser_port), "--data-dir", str(self.data_dir), *self.args],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def log(self) -> str:
        """What the server printed so far."""
        return self.log_path.read_text(errors="replace")

    def _restarted_on_a_taken_port(self) -> bool:
        """Start again on new ports if another process took the free port before the server bound it."""
        if not self._retries or not any(m in self.log() for m in PORT_TAKEN):
            return False
        self._retries -= 1
        self._log.close()
        self._start()
        return True

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        """Wait until the dashboard answers and the controller runs."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if self._restarted_on_a_taken_port():
                    continue
                raise RuntimeError(f"kneetune serve exited ({self.proc.returncode}):\n{self.log()}")
            with contextlib.suppress(urllib.error.URLError, OSError), \
                    urllib.request.urlopen(self.url + "/api/auth/setup", timeout=1) as r:
                if r.status == 200 and "dashboard at" in self.log():
                    return
            time.sleep(0.2)
        raise TimeoutError(f"kneetune serve did not become ready:\n{self.log()}")

    def stop(self) -> None:
        """Ctrl-C the supervisor and wait for a clean shutdown."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def login(client, name: str) -> None:
    """Log an httpx client in; it then sends the CSRF header on every request."""
    r = client.post("/api/auth/login", json={"username": name, "password": PASSWORD})
    r.raise_for_status()
    client.headers["X-CSRF-Token"] = r.json()["csrf_token"]


def wait_controller(client, timeout_s: float = 60.0) -> dict:
    """Poll /api/status until the controller runs; its body."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = client.get("/api/status").json()
        if body["controller"]["running"] and body["controller"].get("state"):
            return body
        time.sleep(0.2)
    raise TimeoutError(json.dumps(body))


class ServerOnly(Served):
    """Only the server process (``python -m server.process``): no controller, no 3D view; quick to start."""

    LOG_NAME = "server.log"

    def _start(self) -> None:
        self.port = free_port()
        self.viser_port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "KNEETUNE_PORT": str(self.port), "KNEETUNE_HOST": "127.0.0.1",
               "KNEETUNE_DATA_DIR": str(self.data_dir), "KNEETUNE_VIEW_3D": "false"}
        env.pop("KNEETUNE_SHM_NAME", None)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([sys.executable, "-m", "server.process"], cwd=ROOT, env=env,
                                     stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Wait until the server answers."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if self._restarted_on_a_taken_port():
                    continue
                raise RuntimeError(f"the server exited ({self.proc.returncode}):\n{self.log()}")
            with contextlib.suppress(urllib.error.URLError, OSError), \
                    urllib.request.urlopen(self.url + "/api/auth/setup", timeout=1) as r:
                if r.status == 200:
                    return
            time.sleep(0.1)
        raise TimeoutError(f"the server did not become ready:\n{self.log()}")
