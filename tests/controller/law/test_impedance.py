"""ViscImp (eq. 1) and NeurImp (eq. 2-4), by hand and through the whole tick."""

import math

import numpy as np
import pytest
from scipy import signal

from controller.law import TickState, compile_config, step
from controller.law.impedance import NeurImpState, activation_zoh, neurimp, viscimp
from controller.law.params import ACTIVATION_WN_RAD_S, ACTIVATION_ZETA, ControllerConfig, GainSchedule, Limits

from ...support.helpers import frame

DT = 0.001
ACT = activation_zoh(ACTIVATION_WN_RAD_S, ACTIVATION_ZETA, DT)
WIDE = Limits(torque_max_nm=400, torque_rate_max_nm_s=100000, adaptive_torque_max_nm=40)


def _gains(s, scale=1.0):
    g = GainSchedule().state(s)
    return (g.K * scale, g.B * scale, g.k_i * scale, g.b_i * scale, g.k_MS * scale, g.b_MS * scale,
            g.k_GTO, g.theta_set_deg)


@pytest.mark.parametrize("s", [1, 2, 3, 4])
def test_viscimp_hand_computed_in_every_state(s):
    g = GainSchedule().state(s)
    theta = g.exit_theta_deg + (-3.0 if s != 4 else 3.0)   # stays in state s
    dtheta = -2.0 if s != 4 else 40.0
    expected = g.K * (g.theta_set_deg - theta) - g.B * dtheta
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance="viscimp"), limits=WIDE))
    st = TickState(cfg, theta, gait_state=s)
    st, cmd = step(st, frame(0, theta, dtheta), cfg)
    assert cmd.gait_state == s
    assert cmd.tau_impedance_nm == pytest.approx(expected, abs=1e-12)
    assert cmd.knee_torque_nm == pytest.approx(expected, abs=1e-12)
    assert viscimp(_gains(s), theta, dtheta) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("s", [1, 2, 3, 4])
def test_neurimp_first_tick_hand_computed_in_every_state(s):
    # Resting knee at theta0 in the delay line, zero activation; then theta, dtheta.
    g = GainSchedule().state(s)
    theta0 = 4.0
    theta = g.exit_theta_deg + (-3.0 if s != 4 else 3.0)
    dtheta = -2.0 if s != 4 else 40.0
    u = g.k_MS * (g.theta_set_deg - theta0)       # delayed: theta0, dtheta 0, tau_NIM 0
    a1 = float(signal.step((ACTIVATION_WN_RAD_S**2,
                            [1, 2 * ACTIVATION_ZETA * ACTIVATION_WN_RAD_S, ACTIVATION_WN_RAD_S**2]),
                           T=[0, DT])[1][1])
    expected = g.k_i * (g.theta_set_deg - theta) - g.b_i * dtheta + a1 * u
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance="neurimp"), limits=WIDE))
    st = TickState(cfg, theta0, gait_state=s)
    st, cmd = step(st, frame(0, theta, dtheta), cfg)
    assert cmd.tau_impedance_nm == pytest.approx(expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("s", [1, 2])
def test_neurimp_steady_state_matches_the_closed_gto_loop(s):
    g = _gains(s)
    st = NeurImpState(40, 0.0)
    theta = 3.0
    for _ in range(5000):
        tau = neurimp(st, g, ACT, theta, 0.0)
    e = g[7] - theta
    assert tau == pytest.approx((g[2] + g[4]) * e / (1 - g[6]), rel=1e-6)


def test_reflex_delay_of_40_ms_is_visible():
    g = _gains(1)                       # k_MS, k_GTO > 0
    st = NeurImpState(40, 2.0)
    for _ in range(3000):               # settle at 2 deg
        tau_before = neurimp(st, g, ACT, 2.0, 0.0)
    intrinsic_before = g[2] * (g[7] - 2.0)
    reflex = []
    for _ in range(60):                 # step to 6 deg at tick 0
        tau = neurimp(st, g, ACT, 6.0, 0.0)
        reflex.append(tau - g[2] * (g[7] - 6.0))
    steady_reflex = tau_before - intrinsic_before
    assert all(r == pytest.approx(steady_reflex, abs=1e-9) for r in reflex[:40])
    assert abs(reflex[41] - steady_reflex) > 1e-3   # the reflex answers after T_d


def test_activation_step_response_has_the_overshoot_and_rise_time_of_wn_and_zeta():
    # isolate the filter: excitation u = 1 through k_MS, no intrinsic part, no GTO
    g = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0)
    st = NeurImpState(40, 0.0)
    y = np.array([neurimp(st, g, ACT, 0.0, 0.0) for _ in range(2000)])
    t = (np.arange(2000) + 1) * DT
    wn, z = ACTIVATION_WN_RAD_S, ACTIVATION_ZETA
    _, y_ct = signal.step((wn**2, [1, 2 * z * wn, wn**2]), T=np.arange(2001) * DT)
    y_ct = y_ct[1:]                                  # tick k answers at t = (k + 1) dt
    assert np.max(np.abs(y - y_ct)) < 1e-9          # exact discretisation
    overshoot = y.max() - 1.0
    assert overshoot == pytest.approx(math.exp(-math.pi * z / math.sqrt(1 - z * z)), abs=1e-4)  # 4.6 %
    t10 = t[np.argmax(y >= 0.1)]
    t90 = t[np.argmax(y >= 0.9)]
    # second-order rise time (10-90 %) for zeta = 0.7, omega_n = 4.4 pi: about 0.155 s
    assert t90 - t10 == pytest.approx((1 - 0.4167 * z + 2.917 * z * z) / wn, rel=0.05)


def _gto_loop_response(k_gto, ticks=20000):
    g = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, k_gto, 0.0)
    st = NeurImpState(40, 0.0)
    st.tau[0] = 10.0                     # an impulse of force in the delayed loop
    return max(abs(neurimp(st, g, ACT, 0.0, 0.0)) for _ in range(ticks)), abs(neurimp(st, g, ACT, 0.0, 0.0))


@pytest.mark.parametrize("k_gto", [0.1, 0.5])   # Table I, and Table I x 5 (the simulation)
def test_gto_positive_feedback_loop_is_stable_with_table_i(k_gto):
    peak, last = _gto_loop_response(k_gto)
    assert last < 1e-6 * peak


def test_gto_loop_beyond_unity_gain_diverges():
    # the check in params refuses this; here the raw law shows why
    _, last = _gto_loop_response(1.2, ticks=10000)
    assert last > 10.0
