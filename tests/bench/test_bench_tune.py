"""`kneetune bench tune` measures and prints; the rate is read from its JSON, never asserted."""

import json

from controller.bench.tune import measure
from controller.tune import TuneOptions


def test_bench_tune_prints_the_rate_of_a_small_study():
    r = measure(3, workers=1)
    print(json.dumps(r))
    assert r["engine"] == "in-process" and r["evaluations"] == 3
    assert r["walks"] == 3 * TuneOptions.model_fields["seeds"].default
    assert r["evaluations_per_s"] > 0 and r["projected_200_evaluations_s"] > 0
