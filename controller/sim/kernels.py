"""Compiled (numba) kernel of the walking simulator: one 1 kHz RK4 step of the leg.

The equations are `controller.law.dynamics`' scalar functions, compiled here unchanged. The kernel
works on three preallocated float64 arrays and allocates nothing per step:

``x`` (state and outputs, see the ``X_*`` indices), ``p`` (parameters, ``P_*``) and ``tab``
(Winter's stride on a uniform phase grid, columns ``C_*``; angles rad, rates per unit of
Winter phase, loads per kg).

Gait model. Prosthetic stance (Winter phase 0 .. ``stance_fraction_winter``) runs model (c):
the double inverted pendulum on a fixed ankle pivot with the feed-forward hip force and moment
and the hip held on its measured path (`controller.sim.stance.HipHold`). In both, the
prosthesis' mechanical end stops act as a stiff spring-damper beyond ``P_STOP_MIN/MAX``. Swing runs model (a)
with the residual-limb thigh prescribed from the data (the user's hip drives it) and only the
prosthetic shank free; at toe-off the thigh's mismatch to the data (angle and rate) decays
critically damped with time constant ``P_TAU_OFF``. Stance and swing are each time-normalised
separately to the stride's stance and swing durations.
"""

from __future__ import annotations

import math

from numba import njit

from ..law import dynamics
from ..units import DEG_PER_RAD

# state / outputs
X_TH_T, X_TH_S, X_W_T, X_W_S, X_T, X_MODE, X_OFF, X_OFFW, X_T_SW = range(9)
(X_KNEE, X_DKNEE, X_THIGH, X_DTHIGH, X_S_THIGH, X_S_DTHIGH, X_S_SHANK, X_S_DSHANK, X_REF, X_DREF,
 X_EVENT, X_HOLD_X, X_HOLD_Y) = range(10, 23)
X_SIZE = 24
# parameters
P_ST = 0          # 8 stance ChainCoeffs
P_SW = 8          # 8 swing ChainCoeffs
(P_T_STRIDE, P_SIGMA, P_SIGMA_W, P_MASS, P_KX, P_BX, P_KY, P_BY, P_TAU_OFF, P_DT, P_ANKLE,
 P_STOP_MIN, P_STOP_MAX, P_STOP_K, P_STOP_B) = range(16, 31)
P_SIZE = 31
# table columns
C_TH_T, C_TH_S, C_W_T, C_W_S, C_ALPHA_T, C_FX, C_FY, C_MH, C_HIP_AX, C_HIP_AY, C_MA, C_DTH_T, C_DTH_S = range(13)
N_COLS = 13
COLUMNS = ("th_t", "th_s", "w_t", "w_s", "alpha_t", "F_x", "F_y", "M_h", "hip_ax", "hip_ay", "M_a", "dth_t", "dth_s")
EVENT_NONE, EVENT_HEEL_STRIKE, EVENT_TOE_OFF = 0.0, 1.0, 2.0


chain_accel = njit(cache=True)(dynamics.chain_accel)
stance_hip = njit(cache=True)(dynamics.stance_hip)
shank_accel = njit(cache=True)(dynamics.shank_accel_prescribed_thigh)
ChainCoeffs = dynamics.ChainCoeffs


@njit(cache=True)
def _coeffs(p, i):
    return ChainCoeffs(p[i], p[i + 1], p[i + 2], p[i + 3], p[i + 4], p[i + 5], p[i + 6], p[i + 7])


@njit(cache=True)
def _lookup(tab, phase_w, col):
    """Linear interpolation of column ``col`` at Winter phase ``phase_w`` (periodic)."""
    n = tab.shape[0] - 1
    u = (phase_w - math.floor(phase_w)) * n
    i = int(u)
    if i >= n:
        i = n - 1
    f = u - i
    return tab[i, col] + f * (tab[i + 1, col] - tab[i, col])


@njit(cache=True)
def _phase(p, t):
    """Winter phase at stride time t, and its rate (1/s): stance and swing normalised apart."""
    T, sig, sig_w = p[P_T_STRIDE], p[P_SIGMA], p[P_SIGMA_W]
    if t < sig * T:
        rate = sig_w / (sig * T)
        return t * rate, rate
    rate = (1.0 - sig_w) / ((1.0 - sig) * T)
    return sig_w + (t - sig * T) * rate, rate


@njit(cache=True)
def _stop_nm(p, th_t, th_s, w_t, w_s):
    """Flexion-positive torque of the prosthesis' mechanical end stops (spring-damper beyond them)."""
    knee = th_t - th_s
    pen = p[P_STOP_MIN] - knee
    if pen > 0.0:
        return p[P_STOP_K] * pen - p[P_STOP_B] * min(w_t - w_s, 0.0)
    pen = knee - p[P_STOP_MAX]
    if pen > 0.0:
        return -p[P_STOP_K] * pen - p[P_STOP_B] * max(w_t - w_s, 0.0)
    return 0.0


@njit(cache=True)
def _stance_f(p, tab, k, th_t, th_s, w_t, w_s, M_k, t, x):
    M_k -= _stop_nm(p, th_t, th_s, w_t, w_s)
    ph, r = _phase(p, t)
    m = p[P_MASS]
    hx, hy, hvx, hvy = stance_hip(k, th_t, th_s, w_t, w_s)
    px, py, pvx, pvy = stance_hip(k, _lookup(tab, ph, C_TH_T), _lookup(tab, ph, C_TH_S),
                                  _lookup(tab, ph, C_W_T) * r, _lookup(tab, ph, C_W_S) * r)
    Fx = -p[P_KX] * (hx - px) - p[P_BX] * (hvx - pvx)
    Fy = -p[P_KY] * (hy - py) - p[P_BY] * (hvy - pvy)
    x[X_HOLD_X] = Fx
    x[X_HOLD_Y] = Fy
    a_t, a_s = chain_accel(k, th_t, th_s, w_t, w_s, _lookup(tab, ph, C_FX) * m + Fx,
                           _lookup(tab, ph, C_FY) * m + Fy, _lookup(tab, ph, C_MH) * m, M_k,
                           p[P_ANKLE] * _lookup(tab, ph, C_MA) * m, 0.0, 0.0)
    return a_t, a_s


@njit(cache=True)
def _thigh(p, tab, t, x):
    """Prescribed swing thigh (angle, rate, acceleration) at stride time t: data + decaying offset."""
    ph, r = _phase(p, t)
    tau = p[P_TAU_OFF]
    s = t - x[X_T_SW]
    o0, ow0 = x[X_OFF], x[X_OFFW]
    e = math.exp(-s / tau)
    c = ow0 + o0 / tau
    off = (o0 + c * s) * e
    offw = e * (ow0 - c * s / tau)
    offa = e * (-ow0 / tau + c * s / (tau * tau) - c / tau)
    return (_lookup(tab, ph, C_TH_T) + off, _lookup(tab, ph, C_W_T) * r + offw,
            _lookup(tab, ph, C_ALPHA_T) * r * r + offa, ph, r)


@njit(cache=True)
def _swing_f(p, tab, k, th_s, w_s, M_k, t, x):
    th_t, w_t, a_t, ph, r = _thigh(p, tab, t, x)
    M_k -= _stop_nm(p, th_t, th_s, w_t, w_s)
    return shank_accel(k, th_t, th_s, w_t, a_t, M_k, _lookup(tab, ph, C_HIP_AX) * r * r,
                       _lookup(tab, ph, C_HIP_AY) * r * r)


@njit(cache=True)
def outputs(x, p, tab):
    """Fill the output slots of ``x`` (deg, deg/s) from the state at stride time x[X_T]."""
    t = x[X_T]
    ph, r = _phase(p, t)
    x[X_KNEE] = (x[X_TH_T] - x[X_TH_S]) * DEG_PER_RAD
    x[X_DKNEE] = (x[X_W_T] - x[X_W_S]) * DEG_PER_RAD
    x[X_THIGH] = x[X_TH_T] * DEG_PER_RAD
    x[X_DTHIGH] = x[X_W_T] * DEG_PER_RAD
    # sound leg: the data half a stride later (in time)
    t2 = t + 0.5 * p[P_T_STRIDE]
    if t2 >= p[P_T_STRIDE]:
        t2 -= p[P_T_STRIDE]
    ph2, r2 = _phase(p, t2)
    x[X_S_THIGH] = _lookup(tab, ph2, C_TH_T) * DEG_PER_RAD
    x[X_S_DTHIGH] = _lookup(tab, ph2, C_W_T) * r2 * DEG_PER_RAD
    x[X_S_SHANK] = _lookup(tab, ph2, C_TH_S) * DEG_PER_RAD
    x[X_S_DSHANK] = _lookup(tab, ph2, C_W_S) * r2 * DEG_PER_RAD
    x[X_REF] = (_lookup(tab, ph, C_TH_T) - _lookup(tab, ph, C_TH_S)) * DEG_PER_RAD
    # d/dt of the reference angle itself (HuMRAC drives angle and rate errors to zero together)
    x[X_DREF] = (_lookup(tab, ph, C_DTH_T) - _lookup(tab, ph, C_DTH_S)) * r * DEG_PER_RAD


@njit(cache=True)
def step(x, p, tab, tau_nm):
    """Advance the leg by one RK4 step of p[P_DT] under the flexion-positive knee torque ``tau_nm``.

    Handles the stance/swing switches at the stride's toe-off and heel strike (reported in
    x[X_EVENT]), then refreshes the outputs. Returns the event code.
    """
    dt = p[P_DT]
    t = x[X_T]
    M_k = -tau_nm
    h = 0.5 * dt
    if x[X_MODE] == 0.0:
        k = _coeffs(p, P_ST)
        a, b, c, d = x[X_TH_T], x[X_TH_S], x[X_W_T], x[X_W_S]
        k1a, k1b = _stance_f(p, tab, k, a, b, c, d, M_k, t, x)
        k2a, k2b = _stance_f(p, tab, k, a + h * c, b + h * d, c + h * k1a, d + h * k1b, M_k, t + h, x)
        c2, d2 = c + h * k1a, d + h * k1b
        k3a, k3b = _stance_f(p, tab, k, a + h * c2, b + h * d2, c + h * k2a, d + h * k2b, M_k, t + h, x)
        c3, d3 = c + h * k2a, d + h * k2b
        c4, d4 = c + dt * k3a, d + dt * k3b
        k4a, k4b = _stance_f(p, tab, k, a + dt * c3, b + dt * d3, c4, d4, M_k, t + dt, x)
        x[X_TH_T] = a + dt / 6.0 * (c + 2.0 * c2 + 2.0 * c3 + c4)
        x[X_TH_S] = b + dt / 6.0 * (d + 2.0 * d2 + 2.0 * d3 + d4)
        x[X_W_T] = c + dt / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        x[X_W_S] = d + dt / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
    else:
        k = _coeffs(p, P_SW)
        b, d = x[X_TH_S], x[X_W_S]
        k1 = _swing_f(p, tab, k, b, d, M_k, t, x)
        k2 = _swing_f(p, tab, k, b + h * d, d + h * k1, M_k, t + h, x)
        k3 = _swing_f(p, tab, k, b + h * (d + h * k1), d + h * k2, M_k, t + h, x)
        k4 = _swing_f(p, tab, k, b + dt * (d + h * k2), d + dt * k3, M_k, t + dt, x)
        x[X_TH_S] = b + dt / 6.0 * (d + 2.0 * (d + h * k1) + 2.0 * (d + h * k2) + (d + dt * k3))
        x[X_W_S] = d + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        th_t, w_t, _, _, _ = _thigh(p, tab, t + dt, x)
        x[X_TH_T] = th_t
        x[X_W_T] = w_t
    t += dt
    event = EVENT_NONE
    T = p[P_T_STRIDE]
    if x[X_MODE] == 0.0 and t >= p[P_SIGMA] * T:
        # toe-off: the thigh's mismatch to the data decays from here on
        ph, r = _phase(p, t)
        x[X_MODE] = 1.0
        x[X_T_SW] = t
        x[X_OFF] = x[X_TH_T] - _lookup(tab, ph, C_TH_T)
        x[X_OFFW] = x[X_W_T] - _lookup(tab, ph, C_W_T) * r
        event = EVENT_TOE_OFF
    elif x[X_MODE] == 1.0 and t >= T:
        t -= T
        x[X_MODE] = 0.0
        event = EVENT_HEEL_STRIKE
    x[X_T] = t
    x[X_EVENT] = event
    outputs(x, p, tab)
    return event
