"""Where numba keeps the compiled kernels: one directory per source tree.

numba's default cache sits in ``__pycache__`` beside each module, and it unpickles a cache index
*before* it compares the source stamp: when an index names a type from a module that has since
moved (an in-place upgrade, a ``git pull``), the import of the old name raises
``ModuleNotFoundError`` instead of recompiling. A directory keyed by a hash of every source file
of the package (paths and contents) never holds an index of another tree.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from pathlib import Path

#: Cache directories of other source trees unused for this long are removed, s.
STALE_AFTER_S = 7 * 24 * 3600.0
#: Environment variable that moves the base of the cache (default: the user's cache directory).
BASE_ENV = "KNEETUNE_CACHE_DIR"


def source_key(package_root: Path) -> str:
    """A 16-hex-digit hash of the relative paths and contents of every ``*.py`` under ``package_root``."""
    h = hashlib.sha256()
    for path in sorted(package_root.rglob("*.py")):
        h.update(path.relative_to(package_root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _base() -> Path:
    env = os.environ.get(BASE_ENV)
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("kneetune", appauthor=False))


def _prune(parent: Path, keep: Path) -> None:
    now = time.time()
    for d in parent.iterdir():
        try:
            if d != keep and d.is_dir() and now - d.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


def configure(package_root: Path | None = None) -> Path | None:
    """Point numba's cache (``NUMBA_CACHE_DIR``) at the directory of this source tree.

    Call before the first ``@njit(cache=True)`` is decorated: numba picks a function's cache
    location then. Returns the directory, or None when it cannot be created (numba then falls
    back to its own locations).
    """
    root = Path(__file__).resolve().parent if package_root is None else package_root
    try:
        parent = _base() / "numba"
        path = parent / f"{root.name}-{source_key(root)}"
        if not path.is_dir():
            path.mkdir(parents=True, exist_ok=True)
            _prune(parent, path)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    numba = sys.modules.get("numba")
    if numba is not None:   # imported before us: its config already read the environment
        numba.config.CACHE_DIR = str(path)
    return path
