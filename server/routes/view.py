"""``/api/view``: where the browser finds the viser 3D view (for the iframe)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel

from ..deps import SettingsDep, ViewerDep

router = APIRouter(prefix="/api/view", tags=["view"])


class ViewPublic(BaseModel):
    """The 3D view's URL on the host the browser used, from the port viser really listens on."""

    available: bool
    url: str | None


def _loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


@router.get("", summary="URL of the 3D leg view")
def get_view(_: ViewerDep, request: Request, settings: SettingsDep) -> ViewPublic:
    scene = getattr(request.app.state, "leg_scene", None)  # set only while the 3D view runs
    if scene is None:
        return ViewPublic(available=False, url=None)
    host = request.url.hostname or "127.0.0.1"
    if _loopback(settings.viser_host) and not _loopback(host):
        return ViewPublic(available=False, url=None)   # only this machine reaches it (kneetune serve --viser-host)
    if ":" in host:
        host = f"[{host}]"
    return ViewPublic(available=True, url=f"http://{host}:{scene.port}/?hideViserLogo")
