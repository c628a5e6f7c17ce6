"""Reproduction of the paper's stance simulations (Table II), with the real controller tick."""

import json
import math

import numpy as np
import pytest

from controller.sim.perturbation import draw_perturbation
from controller.sim.reproduce import PAPER, run_all, run_case
from controller.sim.stance import StanceOptions

pytestmark = pytest.mark.paper


@pytest.fixture(scope="module")
def table():
    return run_all(1.80, 85.0, seed=7)


def _finite(x):
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, list):
        return all(_finite(v) for v in x)
    return x is None or isinstance(x, str | bool) or math.isfinite(x)


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_unperturbed_tracks_within_30_percent_of_paper_over_window(table, imp):
    doc, _ = table
    paper = PAPER["unperturbed"][imp]
    assert 0.7 * paper <= doc["measured_window"]["unperturbed"][imp] <= 1.3 * paper
    # full stance is reported beside it (limited by state 2's 7 deg set-point in late stance)
    assert doc["measured"]["unperturbed"][imp] >= doc["measured_window"]["unperturbed"][imp]


def test_no_nan_anywhere(table):
    doc, res = table
    assert _finite(doc)
    json.dumps(doc)
    for r in res.values():
        for v in vars(r).values():
            assert np.isfinite(v).all()


def test_json_shape(table):
    doc, _ = table
    assert set(doc) == {"paper", "measured", "measured_window", "config", "over_seeds"}
    o = doc["over_seeds"]
    assert o["seeds"] == list(range(10))
    stat = {"mean", "sd", "min", "max"}
    for key in ("rows", "rows_window"):
        assert set(o[key]) == {"unperturbed", "perturbed"}
        assert all(set(o[key]["unperturbed"][i]) == stat for i in ("viscimp", "neurimp"))
        assert all(set(o[key]["perturbed"][i][m]) == stat for i in ("viscimp", "neurimp") for m in ("off", "on"))
    assert isinstance(o["early_state_changes"], int)
    sp = o["spectrum"]
    assert sp["peak_nm"] == 36.0 and sp["band_hz"] == [8.0, 30.0] and len(sp["frequencies_hz"]) == sp["n_components"]
    assert [p["seed"] for p in sp["per_seed"]] == o["seeds"]
    assert doc["measured"]["perturbed"]["viscimp"]["on"] is not None
    for key in ("measured", "measured_window"):
        assert set(doc[key]) == set(PAPER)
        assert set(doc[key]["perturbed"]["neurimp"]) == {"off", "on"}
        assert set(doc[key]["torque_range_nm"]) == set(PAPER["torque_range_nm"])


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_perturbation_moves_the_knee_without_an_early_state_change(table, imp):
    """Over the 10 draws the perturbation moves the knee by more than half a degree rms (it
    perturbs), and never pushes the FSM out of state 2 without HuMRAC (the band's purpose)."""
    o = table[0]["over_seeds"]
    assert o["perturbation_effect_deg"][imp]["off"]["mean"] > 0.5
    assert o["early_state_changes_by_row"][imp]["off"] == 0


def test_perturbation_raises_viscimp_rmse_on_average(table):
    """ViscImp: the mean perturbed RMSE over seeds exceeds the unperturbed one by more than two
    standard errors, full stance and window. (NeurImp's does not: docs/humrac.md.)"""
    o = table[0]["over_seeds"]
    n = len(o["seeds"])
    for key in ("rows", "rows_window"):
        off, base = o[key]["perturbed"]["viscimp"]["off"], o[key]["unperturbed"]["viscimp"]["mean"]
        assert off["mean"] - base > 2 * off["sd"] / math.sqrt(n), (key, off, base)


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_humrac_rejects_the_perturbation_over_seeds(table, imp):
    """Mean over seeds: >= 90 % reduction, and within 0.1 deg of HuMRAC on the unperturbed stance."""
    o = table[0]["over_seeds"]
    p = o["rows"]["perturbed"][imp]
    assert (p["off"]["mean"] - p["on"]["mean"]) / p["off"]["mean"] >= 0.90
    assert abs(p["on"]["mean"] - o["unperturbed_on"]["rows"][imp]["mean"]) <= 0.1


def test_perturbation_without_effect_is_told_apart():
    """The same over-seeds measure reads no effect for a perturbation above the knee's band."""
    from controller.sim.perturbation import PerturbationSpec
    opt = StanceOptions()
    base = run_case(opt, "viscimp")
    spec = PerturbationSpec(band_hz=(60.0, 90.0))
    runs = [run_case(opt, "viscimp", draw_perturbation(s, opt.duration_s, spec)) for s in range(2)]
    assert all(float(np.sqrt(np.mean((r.knee_deg - base.knee_deg) ** 2))) < 0.1 for r in runs)


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_humrac_cuts_the_perturbed_rmse_below_half_a_degree(table, imp):
    doc, _ = table
    p = doc["measured"]["perturbed"][imp]
    assert p["on"] <= 0.5
    assert (p["off"] - p["on"]) / p["off"] >= 0.90


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_humrac_does_not_worsen_unperturbed_tracking(table, imp):
    doc, _ = table
    assert doc["config"]["humrac"]["unperturbed_on"]["full"][imp] <= doc["measured"]["unperturbed"][imp]


def test_humrac_survives_model_mismatch_and_another_perturbation():
    """1.65 m / 60 kg plant against the 1.80 m / 85 kg reference model, seed 3: >= 85 % cut."""
    doc, _ = run_all(1.65, 60.0, seed=3, n_seeds=0)
    for imp in ("viscimp", "neurimp"):
        p = doc["measured"]["perturbed"][imp]
        assert (p["off"] - p["on"]) / p["off"] >= 0.85, (imp, p)
    assert _finite(doc)


def test_undivided_neurimp_damping_tracks_better_than_the_quasi_static_one():
    """The reason for the default ``neurimp_damping="undivided"`` (docs/humrac.md), on 3 seeds."""
    from controller import law
    from controller.sim import reproduce
    from controller.sim.stance import simulate_stance

    opt = StanceOptions()
    rmse = {}
    for damping in ("undivided", "quasi_static"):
        hp = reproduce.SIM_HUMRAC.model_copy(update={"neurimp_damping": damping})
        cfg = law.compile_config(reproduce.controller_config("neurimp", True).model_copy(update={"humrac": hp}))
        rmse[damping] = np.mean([simulate_stance(opt, controller=(cfg, law.TickState(cfg, 1.2), law.step),
                                                 perturbation=draw_perturbation(s, opt.duration_s)).rmse_deg()
                                 for s in range(3)])
    assert rmse["undivided"] < rmse["quasi_static"] - 0.05, rmse


def test_bad_seed_count_is_refused_with_a_message(capsys):
    from argparse import Namespace

    from controller.sim import reproduce
    args = Namespace(json=True, out=None, height=1.80, mass=85.0, seed=7, seeds=-1)
    assert reproduce.main(args) == 2
    assert "--seeds must be 0..1000" in capsys.readouterr().err
