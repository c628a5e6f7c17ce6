"""Stance plant (Fig. 2c): model/data/sign consistency (Case 1), the stabiliser, perturbations."""

import math

import numpy as np
import pytest

from controller.sim.perturbation import PerturbationSpec, draw_perturbation
from controller.sim.stance import HipHold, StanceOptions, simulate_stance

#: Winter's own subject, real time, moving ankle with the measured ankle moment and Winter's
#: measured hip loads: the plant that matches A.5 by inverse dynamics (as tested below); the hip
#: held exactly as in the closed-loop runs (horizontal spring-damper, the default `HipHold`).
CONSISTENT = StanceOptions(geometry="winter_subject", mass_kg=56.7, duration_s=0.601, ankle_moment=True,
                           ankle_motion=True, loads="measured")
BAND = PerturbationSpec(design="band")


def _correction_rms(r):
    return float(np.sqrt(np.mean((r.tau_nm - r.tau_phys_nm) ** 2)))


def test_measured_knee_moment_reproduces_measured_knee_angle():
    """Case 1: Winter's knee moment + a small PD (2 Nm/deg, 0.1 Nms/deg) tracks A.3 within 1 deg."""
    r = simulate_stance(CONSISTENT, knee_pd=(2.0, 0.1))
    assert r.rmse_deg() < 1.0
    assert _correction_rms(r) < 3.0          # the PD hardly has to do anything (0.3 Nm rms)
    assert np.sqrt(np.mean(r.hold_force_n ** 2)) < 10.0   # nor the hip holding (2 N rms)


def test_consistency_check_detects_the_missing_ankle_moment():
    """Without the measured ankle moment (the paper plant) the PD has to do far more."""
    r = simulate_stance(CONSISTENT, knee_pd=(2.0, 0.1))
    bad = CONSISTENT.model_copy(update={"ankle_moment": False})
    r_bad = simulate_stance(bad, knee_pd=(2.0, 0.1))
    assert _correction_rms(r_bad) > 4 * _correction_rms(r)   # the missing ankle moment shows up


def test_paper_plant_without_holding_falls_over():
    """The literal plant (no hip holding, Winter's measured hip loads) leaves the measured segment
    path within the stance."""
    measured = StanceOptions(loads="measured")
    r = simulate_stance(measured.model_copy(update={"hip_hold": HipHold(axes="none")}), knee_pd=(10.0, 0.1))
    ref_t = r.th_t_deg[0]
    dev = np.nanmax(np.abs(r.th_t_deg - ref_t)) if np.isfinite(r.th_t_deg).all() else math.inf
    held = simulate_stance(measured, knee_pd=(10.0, 0.1))
    dev_held = np.max(np.abs(held.th_t_deg - ref_t))
    assert not np.isfinite(r.th_t_deg).all() or dev > 2 * dev_held


def test_consistent_loads_do_not_remove_the_fall_mode():
    """With loads consistent with the reference, the unheld leg still drifts off it exponentially
    (the reference is a solution, not a stable one): the thigh's error grows > 10x from mid to end
    of stance."""
    from controller.sim.gait import stance_reference

    r = simulate_stance(StanceOptions(hip_hold=HipHold(axes="none")), knee_pd=(10.0, 0.1))
    ref = stance_reference(1.11, 85.0)
    err = np.abs(r.th_t_deg - np.degrees([ref.th_t_fn(t) for t in r.t_s]))
    assert err[-1] > 10 * err[len(err) // 2] > 0


def test_band_perturbation_is_seeded_and_bounded():
    """The band design: seeded; peak exactly 36 Nm on the continuous tau_pert; RMS about 15 Nm;
    equal amplitudes on every harmonic of 1/T in 8-30 Hz."""
    a, b, c = draw_perturbation(3, 1.11, BAND), draw_perturbation(3, 1.11, BAND), draw_perturbation(4, 1.11, BAND)
    assert a == b and a != c
    t = np.arange(0, 1.11, 1e-5)
    tau = a.amplitude_nm * np.sin(2 * np.pi * np.outer(t, a.frequencies_hz) + a.phases_rad).sum(axis=1)
    assert np.max(np.abs(tau)) == pytest.approx(36.0, abs=1e-4)
    assert np.max(np.abs(tau)) <= 36.0 + 1e-6
    assert np.sqrt(np.mean(tau**2)) == pytest.approx(15.0, rel=0.03) == a.rms_nm
    assert a.moment_nm(0.123) == pytest.approx(float(
        a.amplitude_nm * np.sin(2 * np.pi * np.array(a.frequencies_hz) * 0.123 + a.phases_rad).sum()))
    h = np.array(a.frequencies_hz) * 1.11
    assert np.allclose(h, np.round(h)) and np.array_equal(np.diff(np.round(h)), np.ones(len(h) - 1))
    assert 8.0 <= min(a.frequencies_hz) < 8.0 + 1 / 1.11 and 30.0 - 1 / 1.11 < max(a.frequencies_hz) <= 30.0


@pytest.mark.parametrize("seed", [0, 5])
def test_paper_perturbation_is_the_text_as_written(seed):
    """The default design: three sinusoids of 15 Nm each, at most 100 Hz and at least one period per
    stance, whose resultant peaks at exactly 36 Nm over the stance (dense sampling, 1 us)."""
    p = draw_perturbation(seed, 1.11)
    assert p == draw_perturbation(seed, 1.11) and p != draw_perturbation(seed + 1, 1.11)
    assert p.design == "paper" and len(p.frequencies_hz) == 3 and p.amplitude_nm == 15.0
    assert all(1 / 1.11 <= f <= 100.0 for f in p.frequencies_hz)
    t = np.arange(0, 1.11 + 5e-7, 1e-6)
    tau = 15.0 * np.sin(2 * np.pi * np.outer(t, p.frequencies_hz) + p.phases_rad).sum(axis=1)
    assert np.max(np.abs(tau)) == pytest.approx(36.0, abs=1e-3)
    assert p.peak_nm == pytest.approx(36.0, abs=1e-5)
    assert p.as_dict()["design"] == "paper"


def test_paper_frequencies_spread_over_the_band():
    """Over 10 seeds the draws are not confined to a sub-band: both below 4 Hz and above 30 Hz occur."""
    fs = np.concatenate([draw_perturbation(s, 1.11).frequencies_hz for s in range(10)])
    assert fs.min() < 4.0 and fs.max() > 30.0


def test_perturbation_spec_refuses_what_cannot_be_drawn():
    with pytest.raises(ValueError, match="100 Hz"):
        PerturbationSpec(band_hz=(10.0, 150.0))
    with pytest.raises(ValueError, match="no harmonic"):
        draw_perturbation(0, 1.11, PerturbationSpec(design="band", band_hz=(10.0, 10.5)))
    with pytest.raises(ValueError, match="cannot reach a 36 Nm peak"):
        PerturbationSpec(n_components=2)


def test_closed_loop_is_deterministic():
    from controller.sim.reproduce import run_case
    p = draw_perturbation(1, 1.11, BAND)
    r1, r2 = run_case(StanceOptions(), "neurimp", p), run_case(StanceOptions(), "neurimp", p)
    assert np.array_equal(r1.knee_deg, r2.knee_deg)
    assert np.isfinite(r1.knee_deg).all()


def test_rk4_at_1khz_is_converged():
    """Plant alone (measured moment, both hip axes held, no sampled feedback): halving the step
    changes the knee trajectory by far less than the 1 deg budget."""
    opt = CONSISTENT.model_copy(update={"hip_hold": HipHold(axes="xy")})
    r1 = simulate_stance(opt)
    r2 = simulate_stance(opt.model_copy(update={"dt_s": 0.0005}))
    assert np.max(np.abs(r1.knee_deg - r2.knee_deg[::2])) < 0.01


def test_inverse_dynamics_loads_make_the_reference_a_solution_of_the_plant():
    """The default plant, driven by the reference's own knee moment, follows theta_phys with no hip
    spring: within 0.5 deg, and the stabilising PD (the plant is open-loop unstable) has little to
    do; with Winter's measured hip loads the same check is degrees off and needs tens of Nm."""
    free = StanceOptions(hip_hold=HipHold(axes="none"))
    r = simulate_stance(free, knee_pd=(10.0, 0.1))
    assert r.rmse_deg() < 0.5
    assert _correction_rms(r) < 5.0
    bad = simulate_stance(free.model_copy(update={"loads": "measured"}), knee_pd=(10.0, 0.1))
    assert bad.rmse_deg() > 5 * r.rmse_deg() and _correction_rms(bad) > 5 * _correction_rms(r)


def test_with_the_hip_spring_the_stabilisers_carry_nothing():
    """Held as in every closed-loop row, the knee PD and the hip spring carry (almost) nothing."""
    r = simulate_stance(StanceOptions(), knee_pd=(2.0, 0.1))
    assert r.rmse_deg() < 0.05
    assert _correction_rms(r) < 0.1
    assert np.sqrt(np.mean(r.hold_force_n ** 2)) < 1.0


def test_inverse_dynamics_solves_the_equations_of_motion():
    """`inverse_dynamics_hip` inverts `chain_accel`: its loads give back the accelerations asked for."""
    from controller.law.dynamics import chain_accel, stance_coeffs
    from controller.sim.stance import inverse_dynamics_hip, stance_leg

    k = stance_coeffs(stance_leg(StanceOptions()))
    state = (1.9, 1.6, 0.4, -0.7)
    F_x, M_h = inverse_dynamics_hip(k, *state, 2.0, -3.0, F_y=-800.0, M_k=25.0, M_a=-40.0, a_x=0.3, a_y=-0.2)
    a_t, a_s = chain_accel(k, *state, F_x, -800.0, M_h, 25.0, -40.0, 0.3, -0.2)
    assert a_t == pytest.approx(2.0, abs=1e-9) and a_s == pytest.approx(-3.0, abs=1e-9)


def test_sound_leg_is_winters_stride_half_a_stride_later_on_the_stance_time_scale():
    from controller.sim.gait import stance_reference, stride_table
    from controller.sim.stance import sound_leg

    opt = StanceOptions()
    s, st = sound_leg(opt), stride_table()
    k = stance_reference(opt.duration_s, opt.mass_kg).time_scale
    assert len(s) == round(opt.duration_s / opt.dt_s) + 1
    j = int(np.argmin(np.abs(st.phase - 0.5)))
    assert s[0][0] == pytest.approx(np.degrees(st.columns["th_t"][j]), abs=1e-6)
    assert s[0][3] == pytest.approx(np.degrees(st.columns["dth_s"][j]) / (k * st.stride_s), abs=1e-6)
