"""The FastAPI application factory of the dashboard server."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

import web as web_pkg
from sessions.clinic import Clinic
from sessions.store import Store, open_store
from sessions.tuning import TuningJobs

from . import errors, viser_scene
from .accounts import Accounts
from .auth import announce_setup
from .deps import attach_state
from .fall_log import FallLog
from .headers import security_headers
from .limits import RequestLimits
from .routes import ROUTERS
from .routes.commands import warn
from .routes.reports import ReportJobs
from .settings import Settings
from .telemetry import Telemetry

#: The browser UI (package data of `web`).
WEB_DIR = Path(web_pkg.__file__).parent


def _last_audit_flush(store: Store) -> None:
    """Audit entries a full disk kept in memory: written now, or printed so they are not lost silently."""
    if store.flush_deferred():
        for entry in store.deferred_entries():
            warn(f"audit entry not written (disk full): {entry!r}")


def install_api(app: FastAPI, web: bool = True) -> None:
    """Add every router (`server.routes.ROUTERS`), the error handlers (`server.errors`), the security
    headers (`server.headers`) and, last, the web UI at ``/``.

    Middleware added before this call runs inside the security headers, so its answers carry them too.
    """
    for router in ROUTERS:
        app.include_router(router)
    errors.install(app)
    app.state.report_jobs = ReportJobs()
    app.middleware("http")(security_headers)
    if web:
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app.

    Parameters
    ----------
    settings : Settings or None
        Default: read from the ``KNEETUNE_*`` environment (as set by `kneetune serve`).
    """
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        announce_setup(Accounts(app.state.store), app.state.setup_token, settings.host, settings.port)
        scene = viser_scene.start_for(app)
        viser_scene.write_view_file(settings, scene)
        falls = FallLog(app.state.telemetry, Clinic(app.state.store)).start()
        yield
        falls.stop()
        if scene is not None:
            scene.stop()
        app.state.tuning_runner.stop_all()
        app.state.report_jobs.worker.stop()
        app.state.telemetry.close()
        _last_audit_flush(app.state.store)
        app.state.store.close()

    app = FastAPI(title="kneetune", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None)  # /docs: served offline by routes.docs
    app.state.settings = settings
    app.state.telemetry = Telemetry(settings)
    attach_state(app, open_store(settings.data_dir))
    for job_id in TuningJobs(app.state.store).interrupt_running():   # their process died with the last server
        warn(f"tuning job {job_id} was running when the server stopped: marked interrupted")
    app.add_middleware(RequestLimits, bind_host=settings.host, allowed_hosts=settings.allowed_hosts,
                       max_body_bytes=settings.max_body_bytes, json_max_depth=settings.json_max_depth)
    install_api(app)
    return app

