"""The search space: every candidate inside the safe bounds, the start at its centre."""

import random

import pytest

from controller.errors import ParameterError
from controller.law.params import GTO_LOOP_GAIN_MAX, GainSchedule, activation_peak_gain
from controller.tune.space import (
    MODEL_FIELDS,
    RESOLUTION,
    SearchSpace,
    check_within_bounds,
    minimum_evaluations,
    safe_bounds,
)


@pytest.mark.parametrize("model", ["neurimp", "viscimp"])
@pytest.mark.parametrize("thresholds", [False, True])
def test_every_corner_of_the_cube_is_a_schedule_inside_the_bounds(model, thresholds):
    space = SearchSpace(GainSchedule(), model, thresholds)
    rng = random.Random(1)
    points = [{c.key: v for c in space.coords} for v in (0.0, 1.0, -3.0, 7.0)]
    points += [{c.key: rng.uniform(-0.5, 1.5) for c in space.coords} for _ in range(200)]
    for u in points:
        change = space.change(u)
        check_within_bounds(change)  # raises if any field leaves its bounds
        for fields in change.values():
            if "k_GTO" in fields:
                assert fields["k_GTO"] * activation_peak_gain() < GTO_LOOP_GAIN_MAX
    tuned = {c.name for c in space.coords}
    assert set(MODEL_FIELDS[model]) <= tuned
    assert ("theta_set_deg" in tuned) == thresholds
    other = MODEL_FIELDS["viscimp" if model == "neurimp" else "neurimp"]
    assert not tuned & set(other)


def test_the_start_maps_to_itself_and_a_window_always_holds_the_start():
    start = GainSchedule(**{**GainSchedule().model_dump(), "state4": {**GainSchedule().state4.model_dump(), "B": 0.9}})
    space = SearchSpace(start, "viscimp")
    assert space.change(space.x0()) == {s: {f: getattr(getattr(start, s), f) for f in ("K", "B")}
                                         for s in ("state1", "state2", "state3", "state4")}
    b4 = next(c for c in space.coords if c.key == "state4.B")
    assert b4.hi >= 0.9 and b4.hi <= safe_bounds("B")[1]


def test_a_threshold_order_the_fsm_cannot_run_is_refused_whole():
    space = SearchSpace(GainSchedule(), "neurimp", thresholds=True)
    with pytest.raises(ParameterError, match=r"state1\.exit_theta_deg must be below"):
        space.schedule({"state1": {"exit_theta_deg": 19.0}, "state2": {"exit_theta_deg": 12.0}})


def test_check_within_bounds_names_the_field():
    with pytest.raises(ParameterError) as e:
        check_within_bounds({"state2": {"K": 11.0, "B": 0.1}})
    assert e.value.problems[0]["field"] == "state2.K"


@pytest.mark.parametrize("model", ["neurimp", "viscimp"])
def test_every_candidate_differs_from_the_start_by_whole_resolution_steps(model):
    start = GainSchedule()
    space = SearchSpace(start, model, thresholds=True)
    rng = random.Random(2)
    for _ in range(100):
        change = space.change({c.key: rng.uniform(-0.2, 1.2) for c in space.coords})
        for c in space.coords:
            steps = (change[c.state][c.name] - c.start) / RESOLUTION[c.name]
            assert abs(steps - round(steps)) < 1e-6, (c.key, change[c.state][c.name])
            assert c.lo - 1e-9 <= change[c.state][c.name] <= c.hi + 1e-9


def test_the_minimum_evaluations_buy_three_generations_after_the_start():
    assert minimum_evaluations("viscimp") == 1 + 3 * 10      # 8 coordinates: CMA-ES's 4 + 3 ln 8 -> 10
    assert minimum_evaluations("neurimp") == 1 + 3 * 12      # 20 coordinates -> 12
    assert minimum_evaluations("neurimp", thresholds=True) > minimum_evaluations("neurimp")
