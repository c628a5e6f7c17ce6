"""The tuning objective: each penalty raises the cost, the body band is fixed and held-out apart."""

import copy

import pytest

from controller.tune import objective as O

BASE = {"stance_rmse_deg": {"mean": 8.0, "sd": 1.0}, "full_cycle_fraction": 1.0, "falls": 0,
        "hip_effort_nm_kg": 1.0, "torque_limited_pct": 2.0, "terminal_impact_fraction": 0.0}


def _with(**kw):
    m = copy.deepcopy(BASE)
    m.update(kw)
    return m


def test_each_term_of_the_cost():
    c0 = O.cost(BASE)
    assert c0 == pytest.approx(8.0 + O.W_HIP * 1.0 + O.W_TORQUE * 2.0)
    assert O.cost(_with(falls=1)) - c0 == pytest.approx(O.W_FALL)
    assert O.cost(_with(full_cycle_fraction=0.97)) - c0 == pytest.approx(O.W_CYCLES * 0.03)
    short = O.cost(_with(full_cycle_fraction=0.9)) - c0
    assert short == pytest.approx(O.W_CYCLES * 0.1 + O.W_CYCLES_SHORT * 0.05)
    assert O.cost(_with(hip_effort_nm_kg=1.2)) > c0
    assert O.cost(_with(terminal_impact_fraction=0.5)) > c0
    assert O.cost(_with(stance_rmse_deg={"mean": None, "sd": None})) >= O.NO_STRIDE_COST


def test_tuning_seeds_walk_the_band_corners_and_held_out_seeds_are_drawn_inside_it():
    assert O.body_factors(0) == (1.0, 1.0)
    corners = {O.body_factors(k) for k in range(1, 5)}
    assert corners == {(1 + a * O.BAND, 1 + b * O.BAND) for a in (-1, 1) for b in (-1, 1)}
    held = [O.body_factors(O.HELDOUT_SEED0 + k) for k in range(20)]
    assert held == [O.body_factors(O.HELDOUT_SEED0 + k) for k in range(20)]  # deterministic
    assert len(set(held)) == 20
    for fh, fm in held:
        assert abs(fh - 1) <= O.BAND and abs(fm - 1) <= O.BAND


def test_a_walk_task_scales_the_patient_by_its_seed():
    t = O.walk_task("neurimp", 1.78, 85.0, 1, 10.0, {}, key=(3, 1))
    assert t["height_m"] == pytest.approx(1.78 * 1.05, abs=1e-4) and t["mass_kg"] == pytest.approx(85 * 0.95)
    assert t["key"] == (3, 1)


def test_hip_effort_above_the_start_on_the_same_seed_costs_extra():
    walks = [{"key": (5, 0), "hip_effort_nm_kg": 1.10, "cost": 10.0},
             {"key": (5, 1), "hip_effort_nm_kg": 1.00, "cost": 10.0},
             {"key": (5, 2), "hip_effort_nm_kg": 2.00, "cost": 10.0}]
    O.add_hip_excess(walks, {0: 1.0, 1: 1.05})
    assert walks[0]["cost"] == pytest.approx(10.0 + O.W_HIP_EXCESS * 0.10)  # above the start's on seed 0
    assert walks[1]["cost"] == 10.0                                        # below: no bonus either
    assert walks[2]["cost"] == 10.0                                        # no start walk on seed 2
