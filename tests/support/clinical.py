"""An app with every router over a real SQLite file and the dashboard's `FakeController`."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.app import install_api
from server.auth import LoginLimiter
from server.deps import attach_state, get_telemetry
from server.settings import Settings
from sessions.store import open_store
from tests.support.fakes import FakeController, add_users, login

#: A custom protocol (as a data file): Table III without minimum walking times.
QUICK_PROTOCOL = {
    "id": "quick", "version": 1, "title": "Table III, no minimum times (tests)", "speed_m_s": 0.75,
    "familiarisation": ["neurimp"], "familiarisation_min_s": 0, "mode_min_s": 0,
    "conditions": [{"label": "1", "modes": ["viscimp", "neurimp"]},
                   {"label": "2", "modes": ["neurimp", "neurimp+humrac"]},
                   {"label": "3", "modes": ["viscimp", "viscimp+humrac"]}],
}


def write_protocol(data_dir: Path, doc: dict) -> None:
    """Put a custom protocol file into ``<data_dir>/protocols``."""
    (data_dir / "protocols").mkdir(parents=True, exist_ok=True)
    (data_dir / "protocols" / f"{doc['id']}.json").write_text(json.dumps(doc))


def make_client(data_dir: Path, role: str | None = "therapist") -> tuple[TestClient, FakeController]:
    """A logged-in client of an app with every router (no web mount, no request limits)."""
    store = open_store(data_dir)
    add_users(store)
    ctl = FakeController()
    app = FastAPI()
    app.state.settings = Settings(data_dir=data_dir, shm_name=None)
    attach_state(app, store, LoginLimiter(max_failures=50, window_s=60))
    install_api(app, web=False)
    app.dependency_overrides[get_telemetry] = lambda: ctl
    c = TestClient(app)
    if role:
        login(c, role)
    return c, ctl


SUBJECT = {"code": "S01", "height_m": 1.78, "mass_kg": 85.0, "prosthetic_side": "right",
           "amputation_level": "knee disarticulation", "notes": "prefers morning sessions"}
