"""Walking simulator (a Plant): determinism, gait events, sound-leg playback, swing model, speed."""

import itertools

import numpy as np
import pytest

from controller import law
from controller.law.dynamics import chain_accel, shank_accel_prescribed_thigh, swing_coeffs, winter_leg
from controller.law.frames import Command
from controller.law.params import ControllerConfig, GainSchedule
from controller.runtime.plant import Plant
from controller.sim import kernels as K
from controller.sim.walking import WalkingOptions, WalkingSim, stride_timing


def _run(sim, seconds, cfg=None):
    cfg = cfg or law.compile_config(ControllerConfig())
    sim.start()
    st = law.TickState(cfg, sim.read().knee_angle_deg)
    rows = []
    for _ in range(round(seconds * 1000)):
        f = sim.read()
        rows.append((f.t_ns, f.knee_angle_deg, f.knee_velocity_deg_s, f.thigh_angle_deg, f.sound_thigh_angle_deg,
                     f.sound_shank_angle_deg, f.reference_knee_angle_deg, f.heel_strike, f.toe_off))
        st, cmd = law.step(st, f, cfg)
        sim.write(cmd)
    sim.stop()
    return np.array(rows, dtype=float)


def test_is_a_plant():
    assert isinstance(WalkingSim(), Plant)


def test_deterministic_for_a_seed():
    opt = WalkingOptions(seed=3, stride_cv=0.03, noise_angle_deg=0.2, noise_rate_deg_s=2.0)
    a, b = _run(WalkingSim(opt), 3.0), _run(WalkingSim(opt), 3.0)
    c = _run(WalkingSim(opt.model_copy(update={"seed": 4})), 3.0)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.isfinite(a).all()


def test_gait_events_follow_the_stride_timing():
    sim = WalkingSim(WalkingOptions())
    r = _run(sim, 4.0)
    hs = np.nonzero(r[:, 7])[0] / 1000.0
    to = np.nonzero(r[:, 8])[0] / 1000.0
    T, sigma = sim.stride_s, sim.sigma
    assert hs[0] == 0.0
    assert np.allclose(np.diff(hs), T, atol=0.0015)
    assert np.allclose(to[: len(hs)] - hs[: len(to)], sigma * T, atol=0.0015)


def test_stride_timing_from_speed():
    """Schwartz 2008: slower walking, longer stride and larger stance share; 0.75 m/s ~ paper's 1.11 s stance."""
    T_slow, s_slow = stride_timing(WalkingOptions(speed_m_s=0.75))
    T_fast, s_fast = stride_timing(WalkingOptions(speed_m_s=1.4))
    assert T_slow > T_fast and s_slow > s_fast
    assert 0.85 < T_slow * s_slow < 1.2
    stride_s, _ = stride_timing(WalkingOptions(cadence_steps_min=100))
    assert stride_s == pytest.approx(1.2)


def test_sound_leg_is_the_data_half_a_stride_later():
    sim = WalkingSim(WalkingOptions())
    r = _run(sim, 2 * sim.stride_s + 0.01)
    n_half = round(sim.stride_s / 2 * 1000)
    # the reference knee of the prosthetic side half a stride later = the sound leg's knee now
    sound_knee = r[:, 4] - r[:, 5]
    assert np.max(np.abs(sound_knee[:n_half] - r[n_half:2 * n_half, 6])) < 0.5


def test_swing_model_passive_swing_from_data_toe_off():
    """Winter's speed, no knee torque, from the data's toe-off state: swing peak near the data's."""
    sim = WalkingSim(WalkingOptions(speed_m_s=1.43, cadence_steps_min=60 * 2 / 0.987, stance_fraction=0.609,
                                    mass_kg=56.7))
    sim.start()
    x, p, tab = sim._x, sim._p, sim._tab
    t_to = p[K.P_SIGMA] * p[K.P_T_STRIDE]
    ph, r = K._phase(p, t_to)
    x[K.X_T], x[K.X_MODE], x[K.X_T_SW], x[K.X_OFF], x[K.X_OFFW] = t_to, 1.0, t_to, 0.0, 0.0
    x[K.X_TH_T], x[K.X_TH_S] = K._lookup(tab, ph, K.C_TH_T), K._lookup(tab, ph, K.C_TH_S)
    x[K.X_W_T], x[K.X_W_S] = K._lookup(tab, ph, K.C_W_T) * r, K._lookup(tab, ph, K.C_W_S) * r
    K.outputs(x, p, tab)
    knee, ref = [], []
    while x[K.X_MODE] == 1.0:
        knee.append(x[K.X_KNEE])
        ref.append(x[K.X_REF])
        K.step(x, p, tab, 0.0)
    assert abs(max(knee) - max(ref)) < 10.0


def test_prescribed_thigh_row_matches_the_full_swing_equations():
    k = swing_coeffs(winter_leg(phase="swing"))
    q = (1.9, 1.2, 0.8, -2.0)
    a_t, a_s = chain_accel(k, *q, 0.0, 0.0, 3.0, -4.0, 0.0, 0.5, -1.0)
    assert shank_accel_prescribed_thigh(k, q[0], q[1], q[2], a_t, -4.0, 0.5, -1.0) == pytest.approx(a_s)


def test_torque_sign_flexes_the_knee():
    """A flexion-positive command flexes the simulated knee (in swing, hanging leg)."""
    def knee_after(tau):
        sim = WalkingSim(WalkingOptions())
        sim.start()
        while sim.in_stance:
            sim.write(Command())
        cmd = Command()
        cmd.knee_torque_nm = tau
        k0 = sim.read().knee_angle_deg
        for _ in range(60):
            sim.write(cmd)
        return sim.read().knee_angle_deg - k0
    assert knee_after(20.0) > knee_after(0.0) + 2.0 > knee_after(-20.0) + 4.0


@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_first_stance_matches_the_paper_stance_simulation(imp):
    """Same plant, same tick: configured like Sec. III-A (x hold, no ankle moment, 1.11 s stance,
    gains x5, Winter's measured hip loads), the walking simulator's first stance equals
    `simulate_stance` within 0.1 deg."""
    from controller.sim.gait import stride_table
    from controller.sim.reproduce import controller_config, run_case
    from controller.sim.stance import HipHold, StanceOptions

    sigma = stride_table().stance_fraction
    stride_s = 1.11 / sigma
    sim = WalkingSim(WalkingOptions(hip_hold=HipHold(axes="x"), ankle_moment=False, stance_fraction=sigma,
                                    cadence_steps_min=120 / stride_s))
    cfg = law.compile_config(controller_config(imp))
    r = _run(sim, 1.111, cfg)
    ref = run_case(StanceOptions(loads="measured"), imp)
    assert np.max(np.abs(r[:, 1] - ref.knee_deg)) < 0.1


def test_reference_velocity_is_the_derivative_of_the_reference_angle():
    """Except at the toe-off kink (stance and swing are time-normalised apart)."""
    sim = WalkingSim(WalkingOptions())
    r = _run(sim, 1.5)
    f = WalkingSim(WalkingOptions())
    f.start()
    vel = []
    for _ in range(1500):
        vel.append(f.read().reference_knee_velocity_deg_s)
        f.write(Command())
    err = np.abs(np.gradient(r[:, 6], 0.001) - np.array(vel))[2:-2]
    assert np.percentile(err, 99) < 1.0


# -- Table I on the walking simulator: the cycling target and what stands in its way ----------------
# docs/simulator.md ("The replay simulator") gives the measurements behind these bounds.

def _walk_table_i(imp, seconds, options=None):
    """Closed loop with Table I unscaled: per tick (stride time, in stance, knee, reference, gait state)."""
    cfg = law.compile_config(ControllerConfig(schedule=GainSchedule(impedance=imp), gain_scale=1.0))
    sim = WalkingSim(options or WalkingOptions())
    sim.start()
    st = law.TickState(cfg, sim.read().knee_angle_deg)
    rows = np.zeros((round(seconds * 1000), 5))
    for i in range(len(rows)):
        f = sim.read()
        st, cmd = law.step(st, f, cfg)
        rows[i] = (sim._x[K.X_T], sim.in_stance, f.knee_angle_deg, f.reference_knee_angle_deg, cmd.gait_state)
        sim.write(cmd)
    return rows


def _proper_cycles(rows):
    """(strides that make exactly 1->2, 2->3, 3->4, 4->1 with 1->2 in stance and 3->4 in swing, strides)."""
    hs = np.nonzero(np.diff(rows[:, 0]) < 0)[0] + 1
    s = rows[:, 4].astype(int)
    good = 0
    for a, b in itertools.pairwise(hs):
        ch = np.nonzero(s[a:b] != s[a - 1:b - 1])[0] + a       # a transition on the heel-strike tick counts
        trans = {(s[i - 1], s[i]): rows[i, 1] for i in ch}
        good += (len(ch) == 4 and set(trans) == {(1, 2), (2, 3), (3, 4), (4, 1)}
                 and trans[(1, 2)] == 1.0 and trans[(3, 4)] == 0.0)
    return good, len(hs) - 1


def test_table_i_does_not_cycle_on_the_replay_simulator():
    """Table I unscaled on a residual limb that follows Winter's able-bodied stride: the loading
    response snaps through 1->2->3, state 3 caps the swing below 50 deg and state 4 leaves > 15 deg
    at heel strike (see the tests below), so hardly a stride runs 1->2->3->4->1. This is why the
    default simulator is the closed-loop virtual patient (tests/system/test_virtual_patient_wiring.py
    holds the same target on it)."""
    for imp in ("viscimp", "neurimp"):
        rows = _walk_table_i(imp, 60.0)
        assert np.isfinite(rows).all()
        good, n = _proper_cycles(rows)
        assert n >= 35 and good < 0.1 * n, f"{imp}: {good} of {n} strides cycle"


def _from_data(sim, t):
    """Put the plant on the data's swing state at stride time t (thigh and shank angle and rate)."""
    x, p, tab = sim._x, sim._p, sim._tab
    ph, r = K._phase(p, t)
    x[K.X_T], x[K.X_MODE], x[K.X_T_SW], x[K.X_OFF], x[K.X_OFFW] = t, 1.0, t, 0.0, 0.0
    x[K.X_TH_T], x[K.X_TH_S] = K._lookup(tab, ph, K.C_TH_T), K._lookup(tab, ph, K.C_TH_S)
    x[K.X_W_T], x[K.X_W_S] = K._lookup(tab, ph, K.C_W_T) * r, K._lookup(tab, ph, K.C_W_S) * r
    K.outputs(x, p, tab)


def _viscimp_nm(g, theta_deg, dtheta_deg_s):
    return g.K * (g.theta_set_deg - theta_deg) - g.B * dtheta_deg_s


@pytest.mark.parametrize("speed_m_s, peak_max_deg", [(0.75, 49.5), (1.43, 51.5)])
def test_table_i_state3_caps_the_data_swing_near_50_deg(speed_m_s, peak_max_deg):
    """From the data's own toe-off state, thigh on the data: state 3's 1.4 Nm/deg toward 20 deg
    stops the swing at 48.3 deg (0.75 m/s; 50.5 deg at 1.43 m/s), against 59.6 deg without torque."""
    g3 = GainSchedule().state3
    peaks = []
    for torque in (True, False):
        sim = WalkingSim(WalkingOptions(speed_m_s=speed_m_s))
        sim.start()
        _from_data(sim, sim.sigma * sim.stride_s)
        knee = []
        while sim._x[K.X_MODE] == 1.0 and not (len(knee) > 5 and sim._x[K.X_DKNEE] < 0):
            knee.append(sim._x[K.X_KNEE])
            K.step(sim._x, sim._p, sim._tab, _viscimp_nm(g3, knee[-1], sim._x[K.X_DKNEE]) if torque else 0.0)
        peaks.append(max(knee))
    assert peaks[0] < peak_max_deg
    assert peaks[1] > 57.0


def test_table_i_state4_damping_stops_terminal_extension():
    """From the data's swing peak, state 4 (0.18 Nm/deg, 0.2 Nms/deg) leaves the knee at 31 deg at
    heel strike: 4->1 (< 15 deg) cannot fire in swing."""
    g4 = GainSchedule().state4
    sim = WalkingSim(WalkingOptions())
    sim.start()
    p, tab = sim._p, sim._tab
    ts = np.arange(sim.sigma * sim.stride_s, sim.stride_s, 0.001)
    ref = [K._lookup(tab, K._phase(p, t)[0], K.C_TH_T) - K._lookup(tab, K._phase(p, t)[0], K.C_TH_S) for t in ts]
    _from_data(sim, ts[int(np.argmax(ref))])
    knee = []
    while sim._x[K.X_MODE] == 1.0:
        knee.append(sim._x[K.X_KNEE])
        K.step(sim._x, p, tab, _viscimp_nm(g4, knee[-1], sim._x[K.X_DKNEE]))
    assert min(knee) > g4.exit_theta_deg + 10.0


def test_loading_response_demand_exceeds_table_i_state1():
    """The knee torque that holds the data's loading response (a stiff servo on the reference)
    swings from ~+40 Nm flexion to ~-63 Nm extension within 0.2 s, far beyond state 1's span of
    3.84 Nm/deg x 10 deg = 38 Nm between full extension and its exit angle."""
    g1 = GainSchedule().state1
    sim = WalkingSim(WalkingOptions())
    sim.start()
    cmd = Command()
    tau = []
    for _ in range(300):
        f = sim.read()
        cmd.knee_torque_nm = (30.0 * (f.reference_knee_angle_deg - f.knee_angle_deg)
                              + 0.5 * (f.reference_knee_velocity_deg_s - f.knee_velocity_deg_s))
        tau.append(cmd.knee_torque_nm)
        sim.write(cmd)
    assert max(tau[:60]) > 25.0 and min(tau) < -50.0
    assert max(tau) - min(tau) > 2.0 * g1.K * g1.exit_theta_deg


def test_proper_cycle_counter():
    """The counter accepts one 1->2->3->4->1 per stride (4->1 may fall after heel strike) and
    rejects a stride stuck in state 3 or cycling in swing."""
    def stride(states_stance, states_swing):
        n_st, n_sw = len(states_stance), len(states_swing)
        t = np.arange(n_st + n_sw) / (n_st + n_sw)
        return np.column_stack([t, [1.0] * n_st + [0.0] * n_sw, np.zeros(n_st + n_sw), np.zeros(n_st + n_sw),
                                states_stance + states_swing])
    good = stride([4, 1, 1, 2, 2, 3], [3, 4, 4, 4])
    stuck = stride([3] * 6, [3] * 4)
    in_swing = stride([4] * 6, [1, 2, 3, 4])
    rows = np.vstack([good, good, stuck, in_swing, good, good])   # strides from the first heel strike on
    assert _proper_cycles(rows) == (2, 4)
