"""`kneetune bench sim` runs and prints its JSON (the targets are read from it, not asserted)."""

import json
import math

import pytest

from controller.bench.sim import realtime_factor


@pytest.mark.parametrize("plant", ["patient", "replay"])
def test_bench_sim_prints_a_finite_realtime_factor(capsys, plant):
    r = realtime_factor(2.0, plant=plant)
    print(json.dumps(r))
    assert r["realtime_factor"] > 0 and math.isfinite(r["us_per_tick"])
    assert r["plant"].startswith("PatientPlant" if plant == "patient" else "WalkingSim")
