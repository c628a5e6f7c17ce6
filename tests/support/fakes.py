"""A dashboard app without a controller process: the real command handling of `controller.runtime.loop.Loop`."""

from __future__ import annotations

import tempfile
import threading
import types

from fastapi import FastAPI
from fastapi.testclient import TestClient

from controller import law
from controller.law.params import ControllerConfig
from controller.runtime.ipc import Reply
from controller.runtime.loop import Loop
from server.accounts import ROLES, Accounts
from server.app import create_app
from server.auth import CSRF_HEADER, LoginLimiter, hash_password
from server.deps import get_telemetry
from server.settings import Settings
from sessions.store import Store

PASSWORD = "correct horse battery"


class FakeController:
    """Answers mailbox commands with `Loop.handle` on a loop that never ticks."""

    def __init__(self, config: ControllerConfig | None = None):
        self.loop = Loop(plant=None, config=config or ControllerConfig())
        self.loop.state = law.TickState(self.loop.tcfg)
        self.loop.ring = types.SimpleNamespace(publish_config=lambda doc: None)
        self.sent: list[dict] = []
        self.answering = True
        self._lock = threading.Lock()

    def config(self) -> dict | None:
        return {"config": self.loop.config.model_dump(mode="json"),
                "estop": bool(self.loop.state.safety.estop), "trial_id": 0}

    def send(self, command: dict, timeout_s: float = 1.0) -> Reply:
        with self._lock:
            self.sent.append(command)
            if not self.answering:
                return Reply(False, "the controller did not answer within 2 s; is it running?", {"unconfirmed": True})
            ok, reason, detail = self.loop.handle(command)
            return Reply(ok, reason, detail)


def make_app(store: Store, controller) -> FastAPI:
    """The real app (`server.app.create_app`, no controller segment, no 3D view) with this store,
    a strict login limit and ``controller`` as the controller link (a `FakeController`).

    Without ``with TestClient(app)`` the lifespan does not run (no setup banner, no viser).
    """
    app = create_app(Settings(data_dir=tempfile.mkdtemp(prefix="kneetune-test-"), shm_name=None, view_3d=False,
                              allowed_hosts=("testserver",)))  # the Host of TestClient's requests
    app.state.store.close()
    app.state.store = store
    app.state.limiter = LoginLimiter(max_failures=3, window_s=60)
    app.dependency_overrides[get_telemetry] = lambda: controller
    return app


def add_users(store: Store) -> None:
    """One account per role, each named after its role."""
    h = hash_password(PASSWORD)
    accounts = Accounts(store)
    for role in ROLES:
        accounts.add_user(role, role, h)


def login(client: TestClient, name: str) -> str:
    """Log ``client`` in as ``name``; sets its CSRF header and returns the token."""
    r = client.post("/api/auth/login", json={"username": name, "password": PASSWORD})
    assert r.status_code == 200, r.text
    token = r.json()["csrf_token"]
    client.headers[CSRF_HEADER] = token
    return token
