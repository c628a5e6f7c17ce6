"""The code base passes the type checker with the configuration in pyproject.toml ([tool.mypy]).

mypy, not pyright: it runs from the `test` extra with no Node.js, reads its configuration from
pyproject.toml like ruff, and its per-module overrides give the two levels the project wants
(strict on `controller.law` and `controller.runtime`, every function typed in `server` and `sessions`).
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_clean(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path / "cache")],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-20000:] + proc.stderr
