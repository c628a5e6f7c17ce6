"""What the browser tests share: Debian's Chromium, its flags on this closed network, where screenshots go.

A browser test module starts with ``playwright_api = require_browser()``: playwright's sync API, or the
module is skipped when playwright or Chromium is missing (`.ci/run` installs both, so CI never skips).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

CHROMIUM = os.environ.get("KNEETUNE_CHROMIUM", "/usr/bin/chromium")
#: without the background-networking flags Chromium's calls home are refused by the closed network
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]
#: software WebGL, for viser's 3D view
WEBGL_ARGS = [*ARGS, "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
ARTIFACTS = Path(os.environ.get("KNEETUNE_TEST_ARTIFACTS", Path(__file__).parents[1] / "artifacts"))


def require_browser():
    """playwright's sync API; skips the calling module if playwright or Chromium is missing."""
    api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)", allow_module_level=True)
    return api
