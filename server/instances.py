"""Running ``kneetune serve`` instances, so that other commands find the data directory in use.

Each ``kneetune serve`` writes ``serve-<pid>.json`` (its pid, data directory and addresses) into
the user's runtime directory (``$KNEETUNE_RUNTIME_DIR``, else the platform's, e.g.
``/run/user/<uid>/kneetune``) once its dashboard answers, and removes it when it stops. A file
whose process is gone (a killed server) is ignored and removed. ``kneetune user add`` reads them to
refuse, or warn about, writing accounts to a data directory no running server uses.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import warnings
from pathlib import Path

_NAME = re.compile(r"^serve-(\d+)\.json$")


def runtime_dir() -> Path:
    """``$KNEETUNE_RUNTIME_DIR``, else the platform's user runtime directory for kneetune."""
    env = os.environ.get("KNEETUNE_RUNTIME_DIR")
    if env:
        return Path(env)
    import platformdirs

    with warnings.catch_warnings():   # "XDG_RUNTIME_DIR is not set": its /tmp fallback is fine here
        warnings.simplefilter("ignore")
        return Path(platformdirs.user_runtime_dir("kneetune", appauthor=False))


def make_runtime_dir() -> None:
    """Create the runtime directory (owner only); nothing if it cannot be."""
    with contextlib.suppress(OSError):
        runtime_dir().mkdir(parents=True, exist_ok=True, mode=0o700)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    cmdline = Path(f"/proc/{pid}/cmdline")
    with contextlib.suppress(OSError):   # a reused pid of another program is not a server
        return b"serve" in cmdline.read_bytes()
    return True


def register(data_dir: Path, dashboard_url: str, view_url: str | None) -> Path | None:
    """Announce this process as a running server; returns the file (None if it cannot be written)."""
    try:
        make_runtime_dir()
        path = runtime_dir() / f"serve-{os.getpid()}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"pid": os.getpid(), "data_dir": str(Path(data_dir).resolve()),
                                   "dashboard": dashboard_url, "view": view_url}))
        tmp.replace(path)
        return path
    except OSError:
        return None


def unregister(path: Path | None) -> None:
    """Remove this server's file."""
    if path is not None:
        with contextlib.suppress(OSError):
            path.unlink()


def running() -> list[dict]:
    """The running servers (``pid``, ``data_dir``, ``dashboard``, ``view``), oldest pid first."""
    out = []
    try:
        files = sorted(runtime_dir().iterdir())
    except OSError:
        return []
    for f in files:
        m = _NAME.match(f.name)
        if not m:
            continue
        if not _alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                f.unlink()
            continue
        with contextlib.suppress(OSError, ValueError):
            out.append(json.loads(f.read_text()))
    return sorted(out, key=lambda s: s.get("pid", 0))
