"""The one real `kneetune serve` a system test module shares (`served`), and a server of a test's own
(`own_server`) for a test that leaves it changed for the others (a login window it fills)."""

from __future__ import annotations

import pytest

from tests.support.serve import ServerOnly, serving


@pytest.fixture(scope="module")
def served_data_dir(tmp_path_factory):
    """The data directory `served` starts on (override it in a module to put files there first)."""
    return tmp_path_factory.mktemp("serve")


@pytest.fixture(scope="module")
def served(served_data_dir):
    """A ready `tests.support.serve.Served` (simulator, recorder, uvicorn, viser), stopped after the module."""
    with serving(served_data_dir) as s:
        yield s


@pytest.fixture
def own_server(tmp_path):
    """A ready `tests.support.serve.ServerOnly` (the server process alone, the test's accounts), stopped after it."""
    s = ServerOnly(tmp_path)
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()
