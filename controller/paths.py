"""Where kneetune keeps its data: the data directory, and the tuning studies' storage in it.

The one rule for every part of the product (server, clinic, ``kneetune tune``), so
that none has to ask another for it.
"""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

#: Environment variable that names the data directory.
DATA_DIR_ENV = "KNEETUNE_DATA_DIR"


def default_data_dir() -> Path:
    """``$KNEETUNE_DATA_DIR`` if set, else the platform's user data directory for kneetune."""
    env = os.environ.get(DATA_DIR_ENV)
    return Path(env) if env else Path(platformdirs.user_data_dir("kneetune", appauthor=False))


def tuning_storage(data_dir: str | Path) -> str:
    """The optuna storage URL of the tuning studies: ``tuning.db`` in the data directory (beside the store)."""
    return f"sqlite:///{Path(data_dir).resolve() / 'tuning.db'}"
