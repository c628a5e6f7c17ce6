"""Stance plant (Fig. 2c): model/data/sign consistency (Case 1), the stabiliser, perturbations."""

import math

import numpy as np
import pytest

from controller.sim.perturbation import draw_perturbation
from controller.sim.stance import HipHold, StanceOptions, simulate_stance

#: Winter's own subject, real time, moving ankle with the measured ankle moment: the plant that
#: matches A.5 by inverse dynamics (as tested below); the hip held exactly as in
#: the closed-loop runs (horizontal spring-damper, the default `HipHold`).
CONSISTENT = StanceOptions(geometry="winter_subject", mass_kg=56.7, duration_s=0.601, ankle_moment=True,
                           ankle_motion=True)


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
    """The literal plant (no hip holding) leaves the measured segment path within the stance."""
    r = simulate_stance(StanceOptions(hip_hold=HipHold(axes="none")), knee_pd=(10.0, 0.1))
    ref_t = r.th_t_deg[0]
    dev = np.nanmax(np.abs(r.th_t_deg - ref_t)) if np.isfinite(r.th_t_deg).any() else math.inf
    held = simulate_stance(StanceOptions(), knee_pd=(10.0, 0.1))
    dev_held = np.max(np.abs(held.th_t_deg - ref_t))
    assert not np.isfinite(r.th_t_deg).all() or dev > 2 * dev_held


def test_perturbation_is_seeded_and_bounded():
    """Seeded; peak exactly 36 Nm on the continuous tau_pert; RMS about 15 Nm; equal
    amplitudes on every harmonic of 1/T in 8-30 Hz."""
    a, b, c = draw_perturbation(3, 1.11), draw_perturbation(3, 1.11), draw_perturbation(4, 1.11)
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


def test_perturbation_spec_refuses_a_band_beyond_the_paper():
    from controller.sim.perturbation import PerturbationSpec
    with pytest.raises(ValueError, match="100 Hz"):
        PerturbationSpec(band_hz=(10.0, 150.0))
    with pytest.raises(ValueError, match="no harmonic"):
        draw_perturbation(0, 1.11, PerturbationSpec(band_hz=(10.0, 10.5)))


def test_closed_loop_is_deterministic():
    from controller.sim.reproduce import run_case
    p = draw_perturbation(1, 1.11)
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
