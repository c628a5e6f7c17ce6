"""HuMRAC: linearisation, Lyapunov solve, sign convention, fading, on/off, invalid reference."""

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from controller.law import TickState, compile_config, dynamics, humrac, step
from controller.law.params import ControllerConfig, GainSchedule, HumracParams, Limits
from controller.law.safety import Event
from controller.units import RAD_PER_DEG

from ...support.helpers import bytes_kept, frame

LEG = dynamics.winter_leg(1.80, 85.0, phase="stance", with_hat=True)
CO = humrac.chain_array(dynamics.stance_coeffs(LEG))


def _f(k, x, M_k, tau):
    a_t, a_s = dynamics.chain_accel(k, *x, 0.0, 0.0, 0.0, M_k - tau, 0.0, 0.0, 0.0)
    return np.array([x[2], x[3], a_t, a_s])


@pytest.mark.parametrize("phase", ["stance", "swing"])
@pytest.mark.parametrize("x", [(1.6, 1.35, 0.5, -0.8), (1.9, 1.9, 0.0, 0.0), (2.2, 1.4, -3.0, 4.0)])
def test_analytic_jacobian_matches_finite_differences(phase, x):
    if phase == "stance":
        k = dynamics.stance_coeffs(LEG)
    else:
        k = dynamics.swing_coeffs(dynamics.winter_leg(1.8, 85.0, phase="swing"))
    A = np.zeros(16)
    b3, b4 = humrac._linearise(humrac.chain_array(k), *x, 20.0, A)
    J = np.zeros((4, 4))
    h = 1e-6
    for j in range(4):
        xp, xm = np.array(x, float), np.array(x, float)
        xp[j] += h
        xm[j] -= h
        J[:, j] = (_f(k, xp, 20.0, 0.0) - _f(k, xm, 20.0, 0.0)) / (2 * h)
    b = (_f(k, np.array(x), 20.0, 1e-4) - _f(k, np.array(x), 20.0, -1e-4)) / 2e-4
    assert np.max(np.abs(A.reshape(4, 4) - J)) < 1e-5
    assert (b3, b4) == pytest.approx((b[2], b[3]), rel=1e-6)


def _closed_loop_A(x=(1.6, 1.35, 0.5, -0.8), K=600.0, B=6.0):
    A = np.zeros(16)
    b3, b4 = humrac._linearise(CO, *x, 0.0, A)
    A = A.reshape(4, 4) - np.outer([0, 0, b3, b4], [K, -K, B, -B])
    return A


def test_stance_reference_model_is_not_hurwitz_and_the_abscissa_is_exact():
    A = _closed_loop_A()
    eig = np.linalg.eigvals(A)
    assert eig.real.max() > 0            # the inverted pendulum falls: why eq. 15 needs the shift
    assert humrac.spectral_abscissa(A.ravel().copy()) == pytest.approx(eig.real.max(), abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_lyapunov_solution_residual(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4))
    A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(4)       # Hurwitz
    q = rng.uniform(0.5, 2.0, size=4)
    V = np.zeros(16)
    assert humrac.lyapunov(A.ravel().copy(), q, V, np.zeros((16, 17)))
    V = V.reshape(4, 4)
    assert np.max(np.abs(A.T @ V + V @ A + np.diag(q))) < 1e-9
    assert np.allclose(V, solve_continuous_lyapunov(A.T, -np.diag(q)), atol=1e-9)
    assert np.linalg.eigvalsh(V).min() > 0


def test_design_shifts_a_non_hurwitz_model_so_that_v_is_positive_definite():
    A, V, vpb = np.zeros(16), np.zeros(16), np.zeros(4)
    shift = humrac.design(CO, 1.6, 1.35, 0.5, -0.8, 0.0, 600.0, 6.0, 1.0, np.ones(4), np.ones(4),
                          A, V, np.zeros((16, 17)), vpb)
    assert shift > 1.0
    assert np.linalg.eigvalsh(V.reshape(4, 4)).min() > 0
    As = A.reshape(4, 4)
    assert np.linalg.eigvals(As).real.max() == pytest.approx(-1.0, abs=1e-6)
    assert np.max(np.abs(As.T @ V.reshape(4, 4) + V.reshape(4, 4) @ As + np.eye(4))) < 1e-9
    # ... but for the unshifted A the same V is no Lyapunov function: A^T V + V A = -Q + 2 shift V
    # is indefinite (docs/humrac.md: the shift is a heuristic)
    A0, V4 = _closed_loop_A(), V.reshape(4, 4)
    lam = np.linalg.eigvalsh(A0.T @ V4 + V4 @ A0)
    assert lam.min() < 0 < lam.max() and lam.max() > 100
    assert np.allclose(A0.T @ V4 + V4 @ A0, -np.eye(4) + 2 * shift * V4, atol=1e-6)


def _cfg(enabled=True, **hp):
    hp.setdefault("reference", "given")
    hp.setdefault("Gamma", 3e5)
    hp.setdefault("gamma_s", 0.0)
    hp.setdefault("leakage_per_s", 0.0)
    return compile_config(ControllerConfig(
        schedule=GainSchedule(impedance="viscimp"), gain_scale=5.0, humrac_enabled=enabled,
        limits=Limits(torque_max_nm=300, torque_rate_max_nm_s=1e5, adaptive_torque_max_nm=100),
        humrac=HumracParams(**hp)))


def _stance_frame(i, knee=12.0, ref=8.0, **kw):
    return frame(i, knee, 0.0, thigh_angle_deg=100.0, thigh_velocity_deg_s=0.0,
                 reference_knee_angle_deg=ref, reference_knee_velocity_deg_s=0.0, **kw)


def _stance_rmse(sign, gamma=3e5):
    from controller.sim.perturbation import draw_perturbation
    from controller.sim.reproduce import simulation_limits
    from controller.sim.stance import StanceOptions, simulate_stance

    opt = StanceOptions()
    cfg = compile_config(ControllerConfig(
        schedule=GainSchedule(impedance="viscimp"), gain_scale=5.0, humrac_enabled=sign is not None,
        limits=simulation_limits(),
        humrac=HumracParams(reference="given", phases="stance_only", Gamma=gamma, gamma_s=0.0,
                            sign_convention=sign or "eq9")))
    res = simulate_stance(opt, controller=(cfg, TickState(cfg, 1.2), step),
                          perturbation=draw_perturbation(7, opt.duration_s, dt_s=opt.dt_s))
    return res.rmse_deg("full")


def test_eq9_sign_convention_tracks_and_the_texts_diverges():
    off = _stance_rmse(None)
    assert _stance_rmse("eq9") < 0.1 * off
    assert _stance_rmse("text") > off


def test_switching_on_starts_without_a_step_and_off_fades_out():
    cfg_on, cfg_off = _cfg(True, fade_s=0.1), _cfg(False, fade_s=0.1)
    st = TickState(cfg_off, 12.0, gait_state=2)
    for i in range(-20, 0):
        st, cmd = step(st, _stance_frame(i), cfg_off)
        assert cmd.tau_adaptive_nm == 0.0
    st, cmd = step(st, _stance_frame(0), cfg_on)
    first = cmd.tau_adaptive_nm
    assert abs(first) < 1.0               # k_u-hat(0) = 0 and Gamma ramps in: no step
    taus = []
    for i in range(1, 200):
        st, cmd = step(st, _stance_frame(i), cfg_on)
        taus.append(cmd.tau_adaptive_nm)
    held = taus[-1]
    assert abs(held) > 5.0
    off = []
    for i in range(200, 330):
        st, cmd = step(st, _stance_frame(i), cfg_off)
        off.append(cmd.tau_adaptive_nm)
    steps = np.abs(np.diff([held, *off]))
    assert steps.max() <= abs(held) * 0.001 / 0.1 + 1e-9      # linear fade over fade_s
    assert off[99] == pytest.approx(0.0, abs=1e-9) and off[-1] == 0.0
    assert st.hum.k == list(cfg_on.hum.k_u0)                  # forgotten once faded out


@pytest.mark.parametrize("bad", ["nan_ref", "stale_imu", "nan_thigh"])
def test_invalid_reference_fades_out_with_an_event_and_impedance_continues(bad):
    cfg = _cfg(fade_s=0.05)
    st = TickState(cfg, 12.0, gait_state=2)
    for i in range(100):
        st, cmd = step(st, _stance_frame(i), cfg)
    held = cmd.tau_adaptive_nm
    for i in range(100, 200):
        f = _stance_frame(i)
        if bad == "nan_ref":
            f.reference_knee_angle_deg = math.nan
        elif bad == "stale_imu":
            f.imu_t_ns = 0
        else:
            f.thigh_angle_deg = math.nan
        st, cmd = step(st, f, cfg)
        assert cmd.events & Event.REFERENCE_INVALID
        assert math.isfinite(cmd.knee_torque_nm)
        assert cmd.tau_impedance_nm == pytest.approx(2.09 * 5 * (7 - 12.0))
    assert abs(held) > 1.0 and cmd.tau_adaptive_nm == 0.0


def _clme_frame(i, model, sound_thigh_deg=None):
    lo, hi = model.input_lo, model.input_hi
    mid = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
    if sound_thigh_deg is not None:
        mid[0] = sound_thigh_deg
    return frame(i, 12.0, 0.0, sound_thigh_angle_deg=mid[0], sound_thigh_velocity_deg_s=mid[1],
                 sound_shank_angle_deg=mid[2], sound_shank_velocity_deg_s=mid[3],
                 thigh_angle_deg=mid[4], thigh_velocity_deg_s=mid[5])


def test_clme_reference_outside_the_training_range_fades_humrac_out_with_an_event():
    cfg = _cfg(reference="clme", fade_s=0.05)
    model = cfg.clme
    assert model.input_lo is not None
    st = TickState(cfg, 12.0, gait_state=2)
    for i in range(100):
        st, cmd = step(st, _clme_frame(i, model), cfg)
        assert not cmd.events & Event.REFERENCE_INVALID
        assert math.isfinite(cmd.reference_knee_angle_deg)
    held = cmd.tau_adaptive_nm
    too_far = model.input_hi[0] + 1.0
    for i in range(100, 200):
        st, cmd = step(st, _clme_frame(i, model, sound_thigh_deg=too_far), cfg)
        assert cmd.events & Event.REFERENCE_INVALID
        assert math.isnan(cmd.reference_knee_angle_deg)
        assert cmd.tau_impedance_nm == pytest.approx(2.09 * 5 * (7 - 12.0))
    assert abs(held) > 1.0 and cmd.tau_adaptive_nm == 0.0
    for i in range(200, 300):                                 # back in range: it fades in again
        st, cmd = step(st, _clme_frame(i, model), cfg)
    assert not cmd.events & Event.REFERENCE_INVALID and abs(cmd.tau_adaptive_nm) > 1.0


def test_adaptive_moment_is_bounded_by_its_limit():
    cfg = compile_config(ControllerConfig(
        schedule=GainSchedule(impedance="viscimp"), gain_scale=5.0, humrac_enabled=True,
        limits=Limits(adaptive_torque_max_nm=10), humrac=HumracParams(reference="given", Gamma=3e5)))
    st = TickState(cfg, 12.0, gait_state=2)
    peak = 0.0
    for i in range(500):
        st, cmd = step(st, _stance_frame(i, knee=30.0, ref=5.0), cfg)
        assert abs(cmd.tau_adaptive_nm) <= 10.0
        peak = max(peak, abs(cmd.tau_adaptive_nm))
    assert peak > 9.0                     # it did push against the bound (anti-windup holds it there)


def test_stance_swing_fade_is_linear_over_two_degrees_and_resets_the_incoming_estimate():
    cfg = _cfg(fade_band_deg=2.0)
    st = TickState(cfg, 15.0, gait_state=2)
    for i in range(100):
        st, _ = step(st, _stance_frame(i, knee=15.0, ref=15.0), cfg)
    st.hum.k_sw[:] = [1.0, 2.0, 3.0, 4.0]
    weights = []
    for j, knee in enumerate(np.linspace(17.0, 23.0, 61)):
        f = _stance_frame(100 + j, knee=knee, ref=knee)
        f.knee_velocity_deg_s = 100.0                # 2 -> 3 at 20 deg
        st, _ = step(st, f, cfg)
        weights.append((knee, st.hum.f_st))
        if knee < 18.0:
            assert st.hum.f_st == 1.0
        elif knee > 22.0:
            assert st.hum.f_st == 0.0
        else:
            assert st.hum.f_st == pytest.approx((22.0 - knee) / 4.0, abs=1e-9)
    assert st.hum.k_sw != [1.0, 2.0, 3.0, 4.0]       # reset to k_u0 when the fade began


def test_stance_only_option_keeps_the_stance_model():
    cfg = _cfg(phases="stance_only")
    st = TickState(cfg, 15.0, gait_state=2)
    for j in range(100):
        f = _stance_frame(j, knee=15.0 + j * 0.2, ref=15.0 + j * 0.2)
        f.knee_velocity_deg_s = 200.0
        st, _ = step(st, f, cfg)
    assert st.hum.f_st == 1.0


def test_switch_on_starts_in_the_phase_of_the_gait():
    off, on = _cfg(False), _cfg(True)
    st = TickState(off, 60.0, gait_state=3)              # off, in swing
    assert st.hum.f_st == 0.0
    for i in range(5):
        st, _ = step(st, _stance_frame(i, knee=12.0, ref=12.0), off)
    st.gait_state = 2                                    # the walk went on to stance while off
    st, _ = step(st, _stance_frame(5, knee=12.0, ref=12.0), on)
    assert st.hum.stance and st.hum.f_st == 1.0


def _neurimp_ramp_impedance(g, delay_ticks, wn_rad_s, dt_s, seconds=0.6):
    """Drive eq. 2-4 with a knee ramp at +-v and read (K, B) off the steady state, per degree."""
    from controller.law.impedance import NeurImpState, activation_zoh, neurimp

    act = activation_zoh(wn_rad_s, 0.7, dt_s)
    out = []
    for v in (20.0, -20.0):
        st = NeurImpState(delay_ticks, 0.0)
        n = round(seconds / dt_s)
        for i in range(n):
            theta = v * i * dt_s
            tau = neurimp(st, g, act, theta, v)
        out.append((tau, theta, v))
    (t1, th1, v1), (t2, th2, v2) = out
    # tau = K (theta_set - theta) - B dtheta at both ends: two equations, two unknowns
    a = np.array([[g[7] - th1, -v1], [g[7] - th2, -v2]])
    return np.linalg.solve(a, [t1, t2])


def test_neurimp_closing_gains_are_its_quasi_static_impedance():
    """``neurimp_damping="quasi_static"``: (K, B) = (k_i + k_MS, b_i + b_MS) / (1 - k_GTO), what
    eq. 2-4 give when simulated without delay and activation (1 tick of 10 us, omega_n 1e5 rad/s);
    the default leaves B undivided, half of that at k_GTO = 0.5."""
    g1 = (*(x * 5 for x in (3.84, 0.02, 2.09, 0.02, 1.92, 0.01, 0.1)), 8.0)   # state 1, x 5
    K_sim, B_sim = _neurimp_ramp_impedance(g1, 1, 1e5, 1e-5, seconds=0.05)
    K_rad, B_rad = humrac.closing_gains(g1, True, divide_b=True)
    assert K_rad * RAD_PER_DEG == pytest.approx(K_sim, rel=0.01)
    assert B_rad * RAD_PER_DEG == pytest.approx(B_sim, rel=0.05)
    assert B_sim == pytest.approx((g1[3] + g1[5]) / (1 - g1[6]), rel=0.05)     # 0.3, not 0.15 Nms/deg
    assert humrac.closing_gains(g1, True)[1] * RAD_PER_DEG == pytest.approx(g1[3] + g1[5])


def test_neurimp_with_its_delay_has_negative_low_frequency_damping():
    """What the closing model leaves out: with T_d = 40 ms and the activation lag, a ramp sees
    B = (b_i + b_MS - k_MS T) / (1 - k_GTO) - k_GTO T K / (1 - k_GTO) with T = T_d + 2 zeta / omega_n:
    negative (docs/humrac.md)."""
    from controller.law.params import ACTIVATION_WN_RAD_S, REFLEX_DELAY_S

    g2 = (*(x * 5 for x in (2.09, 0.0, 1.4, 0.02, 1.05, 0.02, 0.0)), 7.0)    # state 2, x 5
    K_sim, B_sim = _neurimp_ramp_impedance(g2, round(REFLEX_DELAY_S / 1e-3), ACTIVATION_WN_RAD_S, 1e-3)
    T = REFLEX_DELAY_S + 2 * 0.7 / ACTIVATION_WN_RAD_S
    assert K_sim == pytest.approx(g2[2] + g2[4], rel=0.01)
    assert B_sim == pytest.approx(g2[3] + g2[5] - g2[4] * T, rel=0.05, abs=0.02)
    assert B_sim < 0


def test_tick_with_humrac_and_the_default_clme_allocates_no_lasting_memory():
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance="neurimp"), humrac_enabled=True))
    assert cfg.source.humrac.reference == "clme" and cfg.clme.features == cfg.source.humrac.clme_model
    st = TickState(cfg, 12.0, gait_state=2)
    frames = [_clme_frame(i, cfg.clme) for i in range(2000)]
    for f in frames[:200]:
        st, cmd = step(st, f, cfg)
    assert not cmd.events & Event.REFERENCE_INVALID and cmd.tau_adaptive_nm != 0.0   # the CLME path runs
    def run():
        for f in frames:
            step(st, f, cfg)

    grown = bytes_kept(run)
    assert grown < 4096, f"{grown} bytes kept after 2000 ticks"
