"""Reproduction of the paper's stance simulations (Table II), with the real controller tick."""

import json
import math

import numpy as np
import pytest

from controller.sim.perturbation import PerturbationSpec, draw_perturbation
from controller.sim.reproduce import PAPER, run_all, run_case
from controller.sim.stance import StanceOptions

pytestmark = pytest.mark.paper

#: Perturbation draws of the module's table (the CLI's default is 10; fewer keep the suite fast).
SEEDS = 4


@pytest.fixture(scope="module")
def table():
    return run_all(1.80, 85.0, seed=7, n_seeds=SEEDS)


def _finite(x):
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, list):
        return all(_finite(v) for v in x)
    return x is None or isinstance(x, str | bool) or math.isfinite(x)


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_unperturbed_rows_over_the_paper_window_and_why_they_exceed_the_paper(table, imp):
    """The headline is the paper's window (all of the simulated stance). A knee that never passes
    the 2->3 angle cannot get below ``paper_window_bound_deg`` there, and that bound is itself
    above the paper's 4.23 / 4.33 deg + 15 %: the late-stance flexion of this reference is out of
    reach of Table I's state 2, whatever the plant."""
    doc, res = table
    assert doc["window"] == "paper" and doc["diagnostic_window"] == "hs_to_20deg"
    bound = doc["config"]["paper_window_bound_deg"]
    assert bound > 1.15 * PAPER["unperturbed"][imp]
    assert not doc["over_seeds"]["early_state_change_unperturbed"][imp]["off"]
    assert doc["measured"]["unperturbed"][imp] >= bound
    assert doc["measured"]["unperturbed"][imp] >= doc["measured_window"]["unperturbed"][imp]
    r = res[f"unperturbed_{imp}"]
    assert doc["measured"]["unperturbed"][imp] == pytest.approx(
        float(np.sqrt(np.mean((r.ref_deg - r.knee_deg) ** 2))), abs=0.01)    # eq. 19 over every sample


def test_the_plant_is_consistent_with_its_reference(table):
    """Item of the JSON: the plant driven by the reference's knee moment, no hip spring, stays
    within 0.5 deg of theta_phys; with Winter's measured hip loads it does not."""
    doc, _ = table
    c = doc["plant_consistency"]
    assert doc["plant_consistency_rmse_deg"] == c["rmse_deg"] < 0.5
    assert c["held"]["rmse_deg"] < 0.05 and c["held"]["hold_force_rms_n"] < 1.0
    assert c["measured_loads"]["free"]["rmse_deg"] > 2.0 and c["measured_loads"]["held"]["correction_rms_nm"] > 20


def test_no_nan_anywhere(table):
    doc, res = table
    assert _finite(doc)
    json.dumps(doc)
    for r in res.values():
        for v in vars(r).values():
            assert np.isfinite(v).all()


def test_json_shape(table):
    doc, _ = table
    assert set(doc) == {"paper", "window", "diagnostic_window", "measured", "measured_window",
                        "plant_consistency_rmse_deg", "plant_consistency", "perturbation", "config", "over_seeds"}
    o = doc["over_seeds"]
    assert o["seeds"] == list(range(SEEDS))
    stat = {"mean", "sd", "min", "max"}
    for key in ("rows", "rows_window"):
        assert set(o[key]) == {"unperturbed", "perturbed"}
        assert all(set(o[key]["unperturbed"][i]) == stat for i in ("viscimp", "neurimp"))
        assert all(set(o[key]["perturbed"][i][m]) == stat for i in ("viscimp", "neurimp") for m in ("off", "on"))
    assert isinstance(o["early_state_changes"], int)
    sp = o["spectrum"]
    assert sp["peak_nm"] == 36.0 and sp["spec"]["design"] == "paper" and len(sp["frequencies_hz"]) == sp["n_components"]
    assert sp["band_hz"] == [round(1 / 1.11, 4), 100.0]
    assert [p["seed"] for p in sp["per_seed"]] == o["seeds"]
    assert doc["perturbation"]["draw"]["seed"] == 7 and doc["perturbation"]["spec"] == sp["spec"]
    assert doc["measured"]["perturbed"]["viscimp"]["on"] is not None
    for key in ("measured", "measured_window"):
        assert set(doc[key]) == set(PAPER)
        assert set(doc[key]["perturbed"]["neurimp"]) == {"off", "on"}
        assert set(doc[key]["torque_range_nm"]) == set(PAPER["torque_range_nm"])
    eq16 = o["humrac_eq16"]
    assert eq16["params"]["phases"] == "stance_swing"
    assert all(len(eq16["per_seed_deg"][i]) == SEEDS and set(eq16["rows"][i]) == stat for i in ("viscimp", "neurimp"))


def test_fsm_excursions_are_counted_and_no_run_is_dropped(table):
    """Every perturbed run is in the statistics; the early state changes are counted per row,
    with their seeds, and the total is their sum."""
    o = table[0]["over_seeds"]
    for w in ("rows", "rows_window"):
        for i in ("viscimp", "neurimp"):
            for m in ("off", "on"):
                runs = o["per_seed_deg"][w][i][m]
                assert len(runs) == SEEDS and all(x is not None for x in runs)
                assert o[w]["perturbed"][i][m]["max"] == pytest.approx(max(runs), abs=1e-3)
    by_row = o["early_state_changes_by_row"]
    assert o["early_state_changes"] == sum(by_row[i][m] for i in by_row for m in by_row[i])
    for i in by_row:
        for m in by_row[i]:
            seeds = o["early_state_change_seeds"][i][m]
            assert len(seeds) == by_row[i][m] and set(seeds) <= set(o["seeds"])


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_band_perturbation_moves_the_knee_without_an_early_state_change(imp):
    """The 8-30 Hz band (the comparison option) moves the knee by more than half a degree rms
    and never pushes the FSM out of state 2 without HuMRAC (what it was chosen for)."""
    from controller.sim.reproduce import _early
    opt = StanceOptions()
    base = run_case(opt, imp)
    for s in range(2):
        r = run_case(opt, imp, draw_perturbation(s, opt.duration_s, PerturbationSpec(design="band")))
        assert float(np.sqrt(np.mean((r.knee_deg - base.knee_deg) ** 2))) > 0.5
        assert not _early(r, 20.0)


def test_paper_perturbation_raises_the_rmse_and_viscimp_suffers_more(table):
    """Over the draws, the paper's perturbation raises both models' mean RMSE over the paper's
    window, and ViscImp's more than NeurImp's (Table II's ordering)."""
    o = table[0]["over_seeds"]
    c = o["paper_comparison"]
    assert c["viscimp"]["perturbation_rise_deg"]["measured"] > 0
    assert c["neurimp"]["perturbation_rise_deg"]["measured"] > 0
    assert c["viscimp_suffers_more"]["measured"] is True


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
    spec = PerturbationSpec(design="band", band_hz=(60.0, 90.0))
    runs = [run_case(opt, "viscimp", draw_perturbation(s, opt.duration_s, spec)) for s in range(2)]
    assert all(float(np.sqrt(np.mean((r.knee_deg - base.knee_deg) ** 2))) < 0.1 for r in runs)


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_humrac_cuts_the_perturbed_rmse_below_a_degree(table, imp):
    doc, _ = table
    p = doc["measured"]["perturbed"][imp]
    assert p["on"] <= 1.0
    assert (p["off"] - p["on"]) / p["off"] >= 0.90


def test_eq16_fade_blows_up_through_the_swing_models_adaptation_rate():
    """Eq. 16 in a stance-only simulation: past the 2->3 angle the swing model (light shank, a
    ~7x larger V P b) adapts with the stance gain and runs away (seed 1, ViscImp); with the stance
    model throughout (the default here) the same run tracks, and with a swing gain 1000x lower the
    blow-up is gone."""
    from controller.sim.reproduce import SIM_HUMRAC, SIM_HUMRAC_EQ16
    opt = StanceOptions()
    p = draw_perturbation(1, opt.duration_s)
    stance_only = run_case(opt, "viscimp", p, humrac=True, humrac_params=SIM_HUMRAC).rmse_deg()
    eq16 = run_case(opt, "viscimp", p, humrac=True, humrac_params=SIM_HUMRAC_EQ16)
    slow = SIM_HUMRAC_EQ16.model_copy(update={"Gamma_swing": SIM_HUMRAC.Gamma / 1000})
    eq16_slow = run_case(opt, "viscimp", p, humrac=True, humrac_params=slow).rmse_deg()
    assert stance_only < 1.0
    assert eq16.rmse_deg() > 10 * stance_only
    assert np.nanmax(eq16.gait_state) >= 3              # the fade happened: the FSM passed 20 deg
    assert eq16_slow < 5.0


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


def _neurimp_humrac_rmse(opt: StanceOptions, spec: PerturbationSpec, seeds: range) -> dict:
    from controller import law
    from controller.sim import reproduce
    from controller.sim.stance import simulate_stance

    rmse = {}
    for damping in ("undivided", "quasi_static"):
        hp = reproduce.SIM_HUMRAC.model_copy(update={"neurimp_damping": damping})
        cfg = law.compile_config(reproduce.controller_config("neurimp", True, hp))
        rmse[damping] = np.mean([simulate_stance(opt, controller=(cfg, law.TickState(cfg, 1.2), law.step),
                                                 perturbation=draw_perturbation(s, opt.duration_s, spec)).rmse_deg()
                                 for s in seeds])
    return rmse


def test_undivided_neurimp_damping_tracks_better_on_the_plant_it_was_chosen_on():
    """The reason for the default ``neurimp_damping="undivided"`` (docs/humrac.md), on 3 seeds of
    the plant and perturbation it was chosen on: Winter's measured hip loads, the 8-30 Hz band."""
    rmse = _neurimp_humrac_rmse(StanceOptions(loads="measured"), PerturbationSpec(design="band"), range(3))
    assert rmse["undivided"] < rmse["quasi_static"] - 0.05, rmse


def test_on_the_consistent_plant_the_quasi_static_damping_tracks_better():
    """With loads consistent with the reference the ordering flips (docs/humrac.md: the default's
    reason no longer holds on the reproduction's plant)."""
    rmse = _neurimp_humrac_rmse(StanceOptions(), PerturbationSpec(), range(2))
    assert rmse["quasi_static"] < rmse["undivided"] - 0.05, rmse


def test_bad_seed_count_is_refused_with_a_message(capsys):
    from argparse import Namespace

    from controller.sim import reproduce
    args = Namespace(json=True, out=None, height=1.80, mass=85.0, seed=7, seeds=-1)
    assert reproduce.main(args) == 2
    assert "--seeds must be 0..1000" in capsys.readouterr().err


def test_reproduce_with_the_papers_clme_reference(table):
    """``--clme paper``: HuMRAC tracks the paper's CLME estimate (sound leg only) instead of
    theta_phys; the rows without HuMRAC do not change, the rows with it do."""
    doc, _ = run_all(1.80, 85.0, seed=7, n_seeds=0, clme="paper")
    h = doc["config"]["humrac"]
    assert h["clme"] == "paper" and h["params"]["reference"] == "clme" and h["params"]["clme_model"] == "mlp_paper"
    assert _finite(doc)
    given = table[0]
    for imp in ("viscimp", "neurimp"):
        assert doc["measured"]["perturbed"][imp]["off"] == given["measured"]["perturbed"][imp]["off"]
        assert abs(doc["measured"]["perturbed"][imp]["on"] - given["measured"]["perturbed"][imp]["on"]) > 1.0


def test_reproduce_refuses_an_unknown_clme_reference():
    from controller.sim.reproduce import humrac_variants
    with pytest.raises(ValueError, match="clme must be one of"):
        humrac_variants("linear")
