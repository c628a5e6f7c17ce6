"""Security headers on every response (an HTTP middleware).

A Content-Security-Policy (own scripts only, the 3D view's origin as the one frame source, never
framed itself), nosniff, no referrer, and ``Cache-Control: no-store`` on ``/api``.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import Request, Response


def _csp(request: Request) -> str:
    host = request.url.hostname or "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    scene = getattr(request.app.state, "leg_scene", None)  # set only while the 3D view runs
    frame = f"http://{host}:{scene.port}" if scene is not None else "'none'"
    script = "'self' 'unsafe-inline'" if request.url.path == "/docs" else "'self'"  # swagger's inline start-up
    return (f"default-src 'self'; script-src {script}; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
            f"connect-src 'self' ws://{request.url.netloc} wss://{request.url.netloc}; frame-src {frame}; "
            "frame-ancestors 'none'; base-uri 'none'; form-action 'self'")


async def security_headers(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
    """Add the security headers a response does not set itself."""
    response = await call_next(request)
    h = response.headers
    h.setdefault("X-Content-Type-Options", "nosniff")
    h.setdefault("X-Frame-Options", "DENY")
    h.setdefault("Referrer-Policy", "no-referrer")
    h.setdefault("Content-Security-Policy", _csp(request))
    if request.url.path.startswith("/api"):
        h.setdefault("Cache-Control", "no-store")
    return response
