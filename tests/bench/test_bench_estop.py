"""`kneetune bench estop` times the e-stop beside concurrent report builds and prints its JSON (speed read,
not asserted: `tests/server/test_report_api.py` holds the generous behavioural bound)."""

import json

import pytest

from server.bench.estop import run

pytestmark = pytest.mark.slow


def test_bench_estop_times_the_estop_until_every_build_ended():
    r = run(builds=2, notes=20, trial_s=2.0, idle_s=1.0)
    print(json.dumps(r))
    assert r["build_states"] == ["done", "done"] and all(t > 0 for t in r["build_took_s"])
    assert r["estop"]["n"] >= 1 and r["estop"]["p99_ms"] <= r["estop"]["max_ms"]
    assert r["status"]["n"] == r["estop"]["n"] and r["idle"]["estop"]["n"] >= 1
