"""`kneetune bench job` runs a dashboard job beside the loop and prints its JSON (read, never asserted on speed)."""

import json

import pytest

from server.bench.job import run

pytestmark = pytest.mark.slow

#: the served system's dashboard jobs made tiny, so the bench ends in seconds
TINY_ENV = {"KNEETUNE_TUNING_SECONDS": "3", "KNEETUNE_TUNING_SEEDS": "1", "KNEETUNE_TUNING_HELDOUT_SEEDS": "1",
            "KNEETUNE_TUNING_HELDOUT_SECONDS": "3", "KNEETUNE_TUNING_WORKERS": "1"}


def test_bench_job_measures_the_loop_beside_a_finished_job(monkeypatch):
    for k, v in TINY_ENV.items():
        monkeypatch.setenv(k, v)
    r = run(evaluations=3, idle_s=1.0)
    print(json.dumps(r))
    assert r["job"]["state"] == "done" and r["job"]["evaluations"] == 3
    assert r["job"]["options"]["seconds"] == 3.0
    for phase in ("idle", "during_job"):
        assert r[phase]["ticks"] > 0 and r[phase]["period_err_p99_us"] >= 0
