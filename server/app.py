"""The FastAPI application factory of the dashboard server."""

from __future__ import annotations

import errno
import sqlite3
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from sessions.store import open_store

from . import routes, viser_scene
from .auth import announce_setup
from .deps import attach_state
from .limits import RequestLimits
from .routes import clinical
from .routes.status import router as status_router
from .settings import Settings
from .telemetry import Telemetry


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app.

    Parameters
    ----------
    settings : Settings or None
        Default: read from the ``KNEETUNE_*`` environment (as set by `kneetune serve`).
    """
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        announce_setup(app.state.store, app.state.setup_token, settings.host, settings.port)
        scene = viser_scene.start_for(app)
        yield
        if scene is not None:
            scene.stop()
        app.state.telemetry.close()
        app.state.store.close()

    app = FastAPI(title="kneetune", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None)  # /docs: served offline by routes.docs
    app.state.settings = settings
    app.state.telemetry = Telemetry(settings)
    app.include_router(status_router)
    attach_state(app, open_store(settings.data_dir))
    clinical.install(app)  # subjects, sessions, trials, questionnaires, reports (before the UI mount)
    app.add_middleware(RequestLimits, bind_host=settings.host, allowed_hosts=settings.allowed_hosts,
                       max_body_bytes=settings.max_body_bytes, json_max_depth=settings.json_max_depth)
    routes.install(app)  # the dashboard's routers, then the web UI at / (last)
    app.add_exception_handler(sqlite3.OperationalError, _store_unavailable)
    app.add_exception_handler(OSError, _disk_error)
    return app


_FREE_SPACE = "free space on the data disk (see the disk figures in /api/status) and try again"


async def _store_unavailable(request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
    """A store that cannot be written (a full disk, a locked file) is a 503 saying so, not a 500."""
    return JSONResponse({"detail": f"the session store could not be written ({exc}), nothing was changed: "
                                   f"{_FREE_SPACE}"}, status_code=503)


async def _disk_error(request: Request, exc: OSError) -> JSONResponse:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return JSONResponse({"detail": f"the data disk is full ({exc.strerror}): {_FREE_SPACE}"}, status_code=503)
    raise exc
