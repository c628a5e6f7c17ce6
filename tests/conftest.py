"""Marks every test under ``tests/system/`` as ``system``: whole-system tests through a real
``kneetune serve`` (processes, ports, browsers), minutes rather than seconds.

The fakes, servers and plants the tests share are in ``tests/support/``. The kneetune loggers write to
the console as in every kneetune process (`controller.logs.configure`), so a test reads their lines on
its captured stderr.
"""

from __future__ import annotations

from pathlib import Path

import pytest

SYSTEM_DIR = Path(__file__).parent / "system"


def pytest_configure(config):
    from controller.logs import configure

    configure()


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SYSTEM_DIR in item.path.parents:
            item.add_marker(pytest.mark.system)
