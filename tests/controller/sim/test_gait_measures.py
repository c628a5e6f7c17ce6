"""The gait and HuMRAC measures of the virtual patient: each on inputs whose answer is known, then
present and sane on a short real walk; the gate checker on constructed walks."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from controller.sim.patient import PatientOptions, VirtualPatient, gates
from controller.sim.patient import body as B
from controller.sim.patient import gait_measures as G
from controller.sim.patient.walk import record_walk, walk_metrics

GAIT_KEYS = {"speed_m_s", "cadence_spm", "stride_s", "stance_s", "step_length_m", "step_asymmetry",
             "trunk_pitch_range_deg", "residual_thigh_flexion_p99_deg", "sound_thigh_flexion_peak_deg",
             "sound_knee_swing_peak_deg", "sound_ankle_pushoff_plantarflexion_deg", "correlation",
             "handrail_at_cap_pct"}
HUMRAC_KEYS = {"reference_invalid_pct", "reference_invalid_stance_pct", "active_pct", "tau_a_at_bound_pct"}


# -- building blocks -------------------------------------------------------------------------

def test_the_normative_curves_are_schwartz_slow():
    hip, knee, ankle = (G.normative(j) for j in ("hip", "knee", "ankle"))
    for b in (hip, knee, ankle):
        assert b.mean_deg.shape == (G.CYCLE_POINTS,)
        assert np.all(b.minus_sd_deg < b.mean_deg) and np.all(b.mean_deg < b.plus_sd_deg)
    # the CSV's Slow rows at 0 % and 60 % of the cycle
    assert hip.mean_deg[0] == pytest.approx(32.8128) and knee.mean_deg[0] == pytest.approx(4.5847)
    assert ankle.mean_deg[60] == pytest.approx(-2.2651) and hip.plus_sd_deg[0] == pytest.approx(38.3202)
    assert 50 < knee.mean_deg.max() < 60 and 60 < int(np.argmax(knee.mean_deg)) < 80   # swing flexion


def test_pearson_of_known_curves():
    t = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    x = np.sin(t)
    assert G.pearson(x, 3 * x + 7) == pytest.approx(1.0)
    assert G.pearson(x, -0.5 * x) == pytest.approx(-1.0)
    assert G.pearson(x, np.cos(t)) == pytest.approx(0.0, abs=1e-9)
    # sin + c cos: r = 1 / sqrt(1 + c^2) over whole periods
    assert G.pearson(x, x + 2 * np.cos(t)) == pytest.approx(1 / math.sqrt(5))
    assert G.pearson(x, np.full_like(x, 4.0)) is None


def test_contact_events_follow_the_plants_debounce():
    load = np.zeros(3000)
    load[:400] = 100.0
    load[900:1500] = 100.0
    load[950:980] = 0.0          # a 30 ms lift 50 ms after contact: not a toe-off
    load[2000:] = 100.0
    hs, to = G.contact_events(load, weight_n=100.0, in_contact=True)
    assert hs.tolist() == [901, 2001] and to.tolist() == [401, 1501]     # reported at the next tick
    # down again 50 ms after a toe-off and staying down: the heel strike comes when the debounce allows
    load = np.zeros(1000)
    load[:300] = 100.0
    load[350:] = 100.0
    hs, to = G.contact_events(load, weight_n=100.0, in_contact=True)
    assert to.tolist() == [301] and hs.tolist() == [401]
    # a load under 2 % of body weight is no contact
    hs, to = G.contact_events(np.where(load > 0, 1.5, 0.0), weight_n=100.0, in_contact=True)
    assert hs.tolist() == [] and to.tolist() == [100]              # the debounce from the start, as the plant


def test_joint_positions_match_mujoco():
    p = VirtualPatient(PatientOptions(subject="A"))
    rng = np.random.default_rng(5)
    m, d = p.model, p.data
    names = {"p_heel": "p_heel", "p_toe": "p_toe", "s_heel": "s_heel", "s_toe": "s_toe"}
    bodies = {"p_knee": "p_shank", "p_ankle": "p_foot", "s_knee": "s_shank", "s_ankle": "s_foot", "hip": "trunk"}
    for _ in range(5):
        q = np.zeros(B.NQ)
        q[B.Q_X], q[B.Q_Z], q[B.Q_PITCH], q[B.Q_HIKE] = rng.uniform(0, 5), rng.uniform(-0.1, 0.05), \
            rng.uniform(-0.4, 0.4), rng.uniform(0, 0.05)
        q[[B.Q_P_HIP, B.Q_S_HIP]] = rng.uniform(-0.6, 1.2, 2)
        q[[B.Q_P_KNEE, B.Q_S_KNEE]] = rng.uniform(0, 1.5, 2)
        q[[B.Q_P_ANKLE, B.Q_S_ANKLE]] = rng.uniform(-0.5, 0.4, 2)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos = G.joint_positions(q, p.geometry)
        for key, site in names.items():
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
            np.testing.assert_allclose(pos[key][0], d.site_xpos[sid][[0, 2]], atol=1e-9)
        for key, body in bodies.items():
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
            np.testing.assert_allclose(pos[key][0], d.xpos[bid][[0, 2]], atol=1e-9)


# -- a constructed walk: known steps, timing and curves ---------------------------------------

T_S, STANCE, LP_M, LS_M, BACK_M, PITCH_DEG = 1.4, 0.62, 0.5, 0.7, 0.25, 3.0


def _constructed_walk(curves: bool, strides: int = 6):
    """Straight legs that plant where a known step pattern puts them.

    The prosthetic foot lands at k S (S = LP + LS), the sound foot LS ahead of it; each lands
    BACK_M ahead of the hip, stays for STANCE of the stride, and swings straight to its next
    landing. With ``curves`` the sound knee and ankle follow scaled Schwartz curves (which moves
    the sound ankle: step lengths are then not the constructed ones).
    """
    g = VirtualPatient(PatientOptions()).geometry
    L = g.L_t + g.L_s
    S = LP_M + LS_M
    v = S / T_S
    tau = LS_M / v                        # sound heel strike after the prosthetic one, s
    n = round(strides * T_S * 1000)
    t = np.arange(n) / 1000.0
    x_hip = v * t - BACK_M

    def foot(t0, x0):
        k = np.floor((t - t0) / T_S)
        ph = (t - t0) / T_S - k
        land = x0 + k * S
        down = ph < STANCE
        return np.where(down, land, land + (ph - STANCE) / (1 - STANCE) * S), down

    xp, dp = foot(0.0, 0.0)
    xs, ds = foot(tau, LS_M)
    th_p, th_s = np.arcsin((xp - x_hip) / L), np.arcsin((xs - x_hip) / L)
    pitch = np.radians(PITCH_DEG) * np.sin(2 * math.pi * t / T_S)
    q = np.zeros((n, B.NQ))
    q[:, B.Q_X], q[:, B.Q_PITCH] = x_hip, pitch
    q[:, B.Q_P_HIP], q[:, B.Q_S_HIP] = th_p - pitch, th_s - pitch
    if curves:
        ph_s = ((t - tau) / T_S) % 1.0 * 100
        pct = np.linspace(0, 100, G.CYCLE_POINTS)
        q[:, B.Q_S_KNEE] = np.radians(0.5 * np.interp(ph_s, pct, G.normative("knee").mean_deg) + 3.0)
        q[:, B.Q_S_ANKLE] = np.radians(-np.interp(ph_s, pct, G.normative("ankle").mean_deg))
    touch = np.zeros((n, 4))
    touch[:, B.S_P_HEEL] = dp * g.mass_kg * 9.81
    touch[:, B.S_S_HEEL] = ds * g.mass_kg * 9.81
    return g, q, touch, th_p, th_s


def _block(curves: bool, strides: int = 6, rail_at_cap_share: float = 0.0):
    g, q, touch, th_p, th_s = _constructed_walk(curves, strides)
    n = len(q)
    fallen = np.zeros(n, bool)
    hs, to = G.contact_events(touch[:, B.S_P_HEEL], g.mass_kg * 9.81, in_contact=True)
    cap = 100.0
    rail = np.full(n, 98.0)                               # below 99 % of the cap
    rail[: round(rail_at_cap_share * n)] = cap
    return G.gait_block(q, touch, fallen, hs, to, g, rail, cap), g, th_p, th_s


def test_a_known_step_pattern_gives_its_step_lengths_timing_and_trunk_range():
    m, g, th_p, _ = _block(curves=False)
    assert set(m) == GAIT_KEYS
    assert m["step_length_m"]["prosthetic"] == pytest.approx(LP_M, abs=2e-3)
    assert m["step_length_m"]["sound"] == pytest.approx(LS_M, abs=2e-3)
    assert m["step_asymmetry"] == pytest.approx(abs(LP_M - LS_M) / (0.5 * (LP_M + LS_M)), abs=0.01)
    assert m["stride_s"] == pytest.approx(T_S, abs=2e-3)
    assert m["cadence_spm"] == pytest.approx(120 / T_S, abs=0.2)
    assert m["stance_s"]["prosthetic"] == pytest.approx(STANCE * T_S, abs=3e-3)
    assert m["stance_s"]["sound"] == pytest.approx(STANCE * T_S, abs=3e-3)
    assert m["speed_m_s"] == pytest.approx((LP_M + LS_M) / T_S, abs=2e-3)
    assert m["trunk_pitch_range_deg"] == pytest.approx(2 * PITCH_DEG, abs=0.02)
    # the sound thigh is furthest forward at its landing, BACK_M ahead of the hip
    assert m["sound_thigh_flexion_peak_deg"] == pytest.approx(
        math.degrees(math.asin(BACK_M / (g.L_t + g.L_s))), abs=0.05)
    assert m["residual_thigh_flexion_p99_deg"] == pytest.approx(float(np.percentile(np.degrees(th_p), 99)), abs=0.01)
    assert m["handrail_at_cap_pct"] == 0.0                     # 98 % of the cap is not at it


def test_known_curves_give_their_correlations_and_peaks():
    m, *_ = _block(curves=True)
    c = m["correlation"]
    assert c["sound_knee"] == pytest.approx(1.0, abs=2e-3)          # 0.5 x Schwartz + 3 deg
    assert c["sound_ankle"] == pytest.approx(-1.0, abs=2e-3)        # the band upside down
    knee, ankle = G.normative("knee").mean_deg, G.normative("ankle").mean_deg
    assert m["sound_knee_swing_peak_deg"] == pytest.approx(0.5 * knee[62:].max() + 3.0, abs=0.3)
    # push-off window: toe-off (62 %) +- 10 %; the ankle is -Schwartz, so its plantarflexion is Schwartz's max there
    assert m["sound_ankle_pushoff_plantarflexion_deg"] == pytest.approx(ankle[52:73].max(), abs=0.3)


def test_handrail_at_its_cap_is_counted():
    m, *_ = _block(curves=False, strides=2, rail_at_cap_share=0.25)
    assert m["handrail_at_cap_pct"] == pytest.approx(25.0, abs=0.01)


def test_humrac_block_on_known_masks():
    n = 1000
    ok = np.ones(n, bool)
    ok[:300] = False
    fallen = np.zeros(n, bool)
    fallen[900:] = True
    on = np.zeros(n)
    on[200:400] = 0.5
    on[400:] = 1.0
    lim = np.zeros(n, bool)
    lim[350:450] = True
    h = G.humrac_block(ok, fallen, np.array([100]), np.array([500]), on, lim)
    assert set(h) == HUMRAC_KEYS
    assert h["reference_invalid_pct"] == pytest.approx(100 * 300 / 900, abs=0.01)   # fallen ticks left out
    assert h["reference_invalid_stance_pct"] == pytest.approx(50.0)                  # 100..299 of 100..499
    assert h["active_pct"] == pytest.approx(100 * 500 / 900, abs=0.01)               # 400..899 at weight 1
    assert h["tau_a_at_bound_pct"] == pytest.approx(100 * 100 / 700, abs=0.01)       # of 200..899
    never = G.humrac_block(ok, fallen, np.array([100]), np.array([500]), np.zeros(n), lim)
    assert never["active_pct"] == 0.0 and never["tau_a_at_bound_pct"] is None


# -- a real walk -----------------------------------------------------------------------------

def test_a_short_real_walk_has_sane_gait_and_humrac_blocks():
    rec = record_walk("neurimp+humrac", 8.0, PatientOptions(seed=1))
    m = walk_metrics(rec, "neurimp+humrac", 8.0)
    g, h = m["gait"], m["humrac"]
    assert set(g) == GAIT_KEYS and set(h) == HUMRAC_KEYS
    assert 0.4 < g["stride_s"] < 4.0 and g["cadence_spm"] == pytest.approx(120 / g["stride_s"], rel=0.01)
    assert g["stride_s"] == pytest.approx(m["stride_s"]["mean"], abs=0.01)     # the same prosthetic strides
    assert 0.2 < g["speed_m_s"] < 1.4
    assert 0 < g["stance_s"]["prosthetic"] < g["stride_s"] and 0 < g["stance_s"]["sound"] < 4.0
    assert all(-1.0 <= v <= 1.0 for v in g["correlation"].values() if v is not None)
    assert g["correlation"]["residual_hip"] is not None and g["correlation"]["sound_knee"] is not None
    assert 0 <= g["handrail_at_cap_pct"] <= 100 and 0 < g["trunk_pitch_range_deg"] < 90
    assert -60 < g["sound_thigh_flexion_peak_deg"] < 120 and 0 <= g["sound_knee_swing_peak_deg"] < 150
    for v in h.values():
        assert 0 <= v <= 100
    assert 0 < h["active_pct"] < 100            # HuMRAC runs, and fades where the CLME extrapolates
    # the sound side's event rule is the plant's: applied to the prosthetic foot it gives the frame's events
    w = rec.plant.mass_kg * 9.81
    hs, to = G.contact_events(rec.touch_n[:, B.S_P_HEEL] + rec.touch_n[:, B.S_P_TOE], w, in_contact=True)
    assert hs.tolist() == np.flatnonzero(rec.gait_event == 1).tolist()
    assert to.tolist() == np.flatnonzero(rec.gait_event == 2).tolist()


# -- the gate checker ------------------------------------------------------------------------

def _row(mode="viscimp", who="S1", case="Table I", **over):
    row = {"case": case, "who": who, "mode": mode, "seed": 0, "falls": 0, "full_cycle_fraction": 1.0,
           "heel_first_fraction": 1.0, "stance_rmse_deg": {"mean": 5.0}, "handrail_load_pct_bw": 2.0,
           "diagnosis": [],
           "strategies": {"hip_time_at_limit_prosthetic_pct": 0.5, "hip_time_at_limit_sound_pct": 1.0},
           "gait": {"stride_s": 1.4, "step_length_m": {"prosthetic": 0.5, "sound": 0.55}, "step_asymmetry": 0.1,
                    "sound_thigh_flexion_peak_deg": 25.0, "residual_thigh_flexion_p99_deg": 40.0,
                    "trunk_pitch_range_deg": 4.0, "sound_knee_swing_peak_deg": 55.0,
                    "sound_ankle_pushoff_plantarflexion_deg": 10.0, "handrail_at_cap_pct": 0.0,
                    "correlation": {"sound_hip": 0.9, "sound_knee": 0.9, "sound_ankle": 0.85, "residual_hip": 0.9}},
           "humrac": {"reference_invalid_stance_pct": 5.0}}
    for k, v in over.items():
        row[k] = v
    return row


def test_gates_pass_a_walk_like_a_persons_and_name_what_fails():
    rows = [_row(m) for m in gates.MODES]
    rows[2]["stance_rmse_deg"] = {"mean": 4.0}           # neurimp+humrac below neurimp's 5.0
    ev = gates.evaluate(rows)
    assert set(ev) == {("S1", m) for m in gates.MODES}
    assert all(c.ok for c in ev[("S1", "neurimp+humrac")].values())
    assert ev[("S1", "viscimp")]["stance RMSE with - without HuMRAC deg"].ok is None      # no HuMRAC there
    # viscimp+humrac's RMSE equals viscimp's: not lower
    assert ev[("S1", "viscimp+humrac")]["stance RMSE with - without HuMRAC deg"].ok is False
    bad = [_row(), _row("neurimp", falls=2, gait={**_row()["gait"], "step_length_m": {"prosthetic": 0.6,
                                                                                     "sound": -0.2}})]
    ev = gates.evaluate(bad)
    fails = {k for k, c in ev[("S1", "neurimp")].items() if c.ok is False}
    assert fails == {"falls (sum over seeds)", "shorter step length m"}
    text = gates.table([{**r, "height_m": 1.78, "mass_kg": 85.0} for r in bad])
    assert "| falls (sum over seeds) | 0 | 1/2 | - |" in text         # met by one of the two columns
    assert "| falls (sum over seeds) | 0 | 0 yes | 2 **no** |" in text


def test_a_bad_tuning_is_told_apart_by_a_new_kind_of_finding():
    base = _row(diagnosis=["worse gait: terminal impact in 99 % of strides (the knee hits its stop)"])
    same = _row(case="state 4 B x0.1",
                diagnosis=["worse gait: terminal impact in 100 % of strides (the knee hits its stop)"])
    worse = _row(case="state 1 K x0.3", diagnosis=["worse gait: stance RMSE 14.6 deg (> 10.0)"])
    bt = gates.bad_tuning([base, same, worse])
    assert bt[("state 4 B x0.1", "S1")].ok is False and bt[("state 1 K x0.3", "S1")].ok is True


def test_the_gate_checker_reads_earlier_walks(tmp_path, capsys):
    rows = [{**_row(m), "height_m": 1.78, "mass_kg": 85.0} for m in gates.MODES]
    f = tmp_path / "gates.json"
    f.write_text(json.dumps(rows))
    assert gates.main(["--rows", str(f), "--no-bench"]) == 0
    out = capsys.readouterr().out
    assert "**S1 (1.78 m / 85 kg; seeds 0)**" in out
    assert "| stance RMSE deg | 3-8 | 5.0 yes | 5.0 yes | 5.0 yes | 5.0 yes |" in out
    # and measures kneetune bench sim's real-time factor once at the end
    assert gates.main(["--rows", str(f)]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("kneetune bench sim")]
    assert len(line) == 1 and "x real time" in line[0]
