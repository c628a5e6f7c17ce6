"""Stride analysis: eq. 19 on a synthetic case with a known answer, Table IV's Delta %, and the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sessions.analysis import AnalysisOptions, analyse_trial, curve_stats, delta_pct, normative_band
from sessions.recording import FILE_DTYPE
from sessions.simulate import simulate_trial

STRIDE = 1000   # ticks (1 s)
TOE_OFF = 600   # ticks after heel strike


def _synthetic(amplitudes, swing_error=50.0) -> np.ndarray:
    """Strides whose stance error is A_k sin (whole periods at 250 Hz), swing error large."""
    n = STRIDE * len(amplitudes) + 1
    r = np.zeros(n, FILE_DTYPE)
    r["tick"] = np.arange(n)
    r["t_ns"] = np.arange(n) * 1_000_000
    r["reference_knee_angle_deg"] = 20 + 10 * np.sin(np.arange(n) * 2 * math.pi / STRIDE)
    err = np.zeros(n)
    for k, a in enumerate(amplitudes):
        s = k * STRIDE
        i = np.arange(TOE_OFF)
        err[s:s + TOE_OFF] = a * np.sin(2 * math.pi * i / 60.0)     # 10 periods of 60 ticks (15 samples at 250 Hz)
        err[s + TOE_OFF:s + STRIDE] = swing_error
        r["gait_events"][s] |= 1
        r["gait_events"][s + TOE_OFF] |= 2
    r["gait_events"][n - 1] |= 1
    r["knee_angle_deg"] = r["reference_knee_angle_deg"] + err
    return r


def test_stance_rmse_per_stride_is_the_known_answer():
    amps = [1.0, 2.0, 3.0, 4.0]
    a = analyse_trial(_synthetic(amps))
    assert a.n_strides == 4 and a.rejected == {}
    assert np.allclose(a.rmse_deg, np.array(amps) / math.sqrt(2), atol=1e-9)   # swing excluded
    s = a.summary()
    assert s["rmse_mean_deg"] == pytest.approx(2.5 / math.sqrt(2))
    assert s["rmse_sd_deg"] == pytest.approx(np.std(amps, ddof=1) / math.sqrt(2))
    assert s["stance_mean_pct"] == pytest.approx(60.0) and s["stride_mean_s"] == pytest.approx(1.0)
    full = analyse_trial(_synthetic(amps), AnalysisOptions(rate_hz=1000))
    assert np.allclose(full.rmse_deg, a.rmse_deg, atol=1e-9)


def test_bad_strides_are_left_out_and_counted():
    r = _synthetic([1.0, 1.0, 1.0, 1.0, 1.0])
    r["gait_events"][STRIDE + TOE_OFF] = 0                       # stride 2 loses its toe off
    r["reference_knee_angle_deg"][2 * STRIDE + 12] = np.nan       # stride 3 has a hole in the reference
    r["gait_events"][4 * STRIDE] = 0                              # strides 4 and 5 merge into a 2 s stride
    a = analyse_trial(r, AnalysisOptions(max_stride_s=1.5))
    assert a.n_strides == 1
    assert a.rejected == {"no toe off": 1, "reference or angle not finite": 1, "stride duration out of range": 1}


def test_a_stride_with_a_fall_of_the_simulated_patient_is_left_out():
    r = _synthetic([1.0, 1.0, 1.0])
    r["fallen"][STRIDE + 100:STRIDE + 300] = 1
    a = analyse_trial(r)
    assert a.n_strides == 2 and a.rejected == {"a fall in the stride": 1}
    old = np.zeros(len(r), [(n, FILE_DTYPE[n]) for n in FILE_DTYPE.names if n not in ("falls", "fallen")])
    for n in old.dtype.names:
        old[n] = r[n]
    assert analyse_trial(old).n_strides == 3        # a recording from before the field: nothing to leave out


def test_normative_reference_and_band_by_speed():
    band = normative_band(0.75, 1.80)
    assert band.band == "Slow" and band.v_star == pytest.approx(0.75 / math.sqrt(9.81 * 0.53 * 1.8))
    assert normative_band(1.6, 1.80).band in ("Fast", "VeryFast")
    assert np.all(band.minus_sd_deg < band.mean_deg) and np.all(band.mean_deg < band.plus_sd_deg)
    r = _synthetic([0.0, 0.0, 0.0])
    pct = np.linspace(0, 100, 101)
    for k in range(3):   # the knee walks exactly the normative mean
        s = k * STRIDE
        r["knee_angle_deg"][s:s + STRIDE + 1] = np.interp(np.arange(STRIDE + 1) / STRIDE * 100, pct, band.mean_deg)
    a = analyse_trial(r, AnalysisOptions(reference="normative"), band)
    assert a.n_strides == 3 and np.all(a.rmse_deg < 1e-9)
    mean, sd = curve_stats(a.knee_cycles_deg)
    # (100 % is the next stride's heel strike, which walks the 0 % value)
    assert np.allclose(mean[:-1], band.mean_deg[:-1], atol=1e-6) and np.allclose(sd[:-1], 0, atol=1e-9)
    with pytest.raises(ValueError, match="normative band"):
        analyse_trial(r, AnalysisOptions(reference="normative"))


def test_delta_pct_as_in_table_iv():
    assert delta_pct(4.95, 5.57) == pytest.approx(12.53, abs=0.01)     # S1, condition 1
    assert delta_pct(7.32, 3.36) == pytest.approx(-54.1, abs=0.1)      # S1, condition 2
    assert delta_pct(None, 3.0) is None


def test_humrac_lowers_the_stance_rmse_on_the_replay_simulator():
    """On the replay walking simulator (thigh on Winter's stride, the reference its knee) HuMRAC
    pulls the knee toward the reference; on the virtual patient that direction is a measurement
    of the simulator's validation (docs/simulator.md), not pinned here."""
    plain = analyse_trial(simulate_trial("neurimp", 20.0, seed=4, sim_plant="replay"))
    adaptive = analyse_trial(simulate_trial("neurimp+humrac", 20.0, seed=4, sim_plant="replay"))
    assert plain.n_strides >= 10 and adaptive.n_strides >= 10
    d = delta_pct(plain.summary()["rmse_mean_deg"], adaptive.summary()["rmse_mean_deg"])
    assert d < -20, d
