"""The app mounts the one router list, `server.routes.ROUTERS`, in its order, and the web UI after it."""

from __future__ import annotations

from fastapi.routing import APIRoute

from server.app import create_app
from server.routes import ROUTERS
from server.settings import Settings


def test_the_openapi_lists_every_route_of_the_router_list_in_its_order(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, shm_name=None, view_3d=False))
    listed = [r.path for router in ROUTERS for r in router.routes if isinstance(r, APIRoute) and r.include_in_schema]
    assert list(app.openapi()["paths"]) == list(dict.fromkeys(listed))
    assert app.routes[-1].name == "web"   # a mount at / matches every path: it must come last
    app.state.store.close()
