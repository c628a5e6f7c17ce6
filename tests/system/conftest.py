"""The one real `kneetune serve` a system test module shares (`served`)."""

from __future__ import annotations

import pytest

from tests.support.serve import serving


@pytest.fixture(scope="module")
def served_data_dir(tmp_path_factory):
    """The data directory `served` starts on (override it in a module to put files there first)."""
    return tmp_path_factory.mktemp("serve")


@pytest.fixture(scope="module")
def served(served_data_dir):
    """A ready `tests.support.serve.Served` (simulator, recorder, uvicorn, viser), stopped after the module."""
    with serving(served_data_dir) as s:
        yield s
