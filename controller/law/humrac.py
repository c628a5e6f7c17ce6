"""HuMRAC: human model reference adaptive control (Sec. II-B, eq. 5-16).

Per tick, for the reference model of the current phase (stance: Fig. 2b, double inverted
pendulum with the HAT as a point mass at the hip; swing: Fig. 2a, double pendulum about the
hip), in radians throughout:

1. Linearise the nonlinear model about the current state x = (theta_t, theta_s, dtheta_t,
   dtheta_s) with analytic Jacobians: A_m, b_m (eq. 5), b_m for a flexion-positive knee torque
   (M_k = -tau on the shank). The affine term is dropped.
2. Close it with the impedance (eq. 7): A = A_m - b_m w, w = (K, -K, B, -B); for NeurImp
   K = (k_i + k_MS) / (1 - k_GTO) and B = b_i + b_MS (option ``neurimp_damping``; delay and
   activation are not modelled; `closing_gains`).
3. Solve the Lyapunov equation (eq. 15) for V. The stance reference model is an inverted
   pendulum, so A is not Hurwitz (fall mode, Re lambda ~ +10 1/s) and eq. 15 has no positive
   definite solution; we solve it for A_s = A - (alpha(A) + margin) I, alpha the spectral
   abscissa, whenever alpha(A) > -margin (option ``shift_margin_per_s``), which keeps V > 0.
   This is a heuristic, not a Lyapunov guarantee: for the unshifted A the same V gives
   A^T V + V A = -Q + 2 (alpha + margin) V, which is indefinite, so the usual MRAC proof that
   e -> 0 and k_u-hat stays bounded does not apply; the bound on tau_a, the projection, the
   leakage and the reset at each fade are what keep the loop bounded (docs/humrac.md).
   *P as a separate weight* (the paper's "forgetting matrix" appears only in the product VP):
   V solves A^T V + V A = -Q and the update uses V P, so P weights the error components.
4. Error e = x_m - x = (0, theta_K - theta_ref, 0, dtheta_K - dtheta_ref) (x_m as in the text
   after eq. 10).
5. Update (eq. 14) k_u-hat' = -Gamma x e^T V P b - sigma k_u-hat (sigma: leakage
   ``leakage_per_s``, 1/s by default, 0 in the paper's stance simulation), projected onto
   |k_i| <= k_u_max; control law (eq. 9) u = u_m - k_u-hat^T x, i.e.
   **tau_a = -k_u-hat^T x** (option ``sign_convention="eq9"``). The text's "k_u-hat^T x equals
   tau_a" (``"text"``) gives positive feedback with eq. 14 as printed and diverges; the test
   suite shows both.
6. Fade stance and swing moments over +-fade_band_deg around the transition angles (eq. 16),
   resetting the incoming estimate to k_u-hat(0) at each fade.
7. Switching on starts from k_u-hat(0) and ramps Gamma, and the moment k_u-hat(0)^T x, in
   over ``fade_s``: tau_a starts at 0 with no step. (Fading the output instead would let the
   estimate wind up while its moment is held back.) A controller started with HuMRAC on
   adapts at full gain from its first tick. Switching off, or a stale or non-finite
   reference or thigh angle (the tick also makes a CLME reference NaN when its inputs leave
   the estimator's training range), freezes the estimate and fades the last moment out over
   ``fade_s``. The bound on tau_a is applied by `controller.law.safety`.

Steps 1-3 run in one compiled kernel every ``relinearise_ticks`` ticks; the rest is plain floats.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..units import RAD_PER_DEG
from . import dynamics
from .impedance import Gains
from .jit import njit
from .params import HumracParams
from .safety import Event

#: The kernels' float64 arrays: 4x4 matrices row-major as 16 entries, vectors of 4, the 16x17 work matrix.
Array = npt.NDArray[np.float64]

_REFERENCE_INVALID = int(Event.REFERENCE_INVALID)


@njit(cache=True)
def _linearise(co: Array, th_t: float, th_s: float, w_t: float, w_s: float, M_k: float,
               A: Array) -> tuple[float, float]:
    """A_m (row-major 4x4 into A) of the chain; returns (b3, b4), the last two rows of b_m."""
    M_tt, M_ss, c, g_t, g_s = co[0], co[1], co[2], co[3], co[4]
    fy = -co[7]
    ct, st = math.cos(th_t), math.sin(th_t)
    cs, ss = math.cos(th_s), math.sin(th_s)
    D = th_t - th_s
    cD, sD = math.cos(D), math.sin(D)
    Q_t = g_t * ct * fy - M_k - c * sD * w_s * w_s
    Q_s = g_s * cs * fy + M_k + c * sD * w_t * w_t
    M_ts = c * cD
    det = M_tt * M_ss - M_ts * M_ts
    a_t = (M_ss * Q_t - M_ts * Q_s) / det
    a_s = (M_tt * Q_s - M_ts * Q_t) / det
    # dQ/dx - (dM/dx) alpha, for x = (th_t, th_s, w_t, w_s)
    r_t0 = -g_t * st * fy - c * cD * w_s * w_s + c * sD * a_s
    r_s0 = c * cD * w_t * w_t + c * sD * a_t
    r_t1 = c * cD * w_s * w_s - c * sD * a_s
    r_s1 = -g_s * ss * fy - c * cD * w_t * w_t - c * sD * a_t
    r_t2, r_s2 = 0.0, 2.0 * c * sD * w_t
    r_t3, r_s3 = -2.0 * c * sD * w_s, 0.0
    for i in range(16):
        A[i] = 0.0
    A[2] = 1.0
    A[7] = 1.0
    A[8] = (M_ss * r_t0 - M_ts * r_s0) / det
    A[9] = (M_ss * r_t1 - M_ts * r_s1) / det
    A[10] = (M_ss * r_t2 - M_ts * r_s2) / det
    A[11] = (M_ss * r_t3 - M_ts * r_s3) / det
    A[12] = (M_tt * r_s0 - M_ts * r_t0) / det
    A[13] = (M_tt * r_s1 - M_ts * r_t1) / det
    A[14] = (M_tt * r_s2 - M_ts * r_t2) / det
    A[15] = (M_tt * r_s3 - M_ts * r_t3) / det
    # tau flexion-positive: M_k = -tau, so dQ_t/dtau = +1, dQ_s/dtau = -1
    return (M_ss + M_ts) / det, (-M_tt - M_ts) / det


@njit(cache=True)
def _hurwitz_after_shift(c3: float, c2: float, c1: float, c0: float, s: float) -> bool:
    """True if all roots of the monic quartic shifted by s (lambda = mu + s) have Re mu < 0."""
    d3 = 4.0 * s + c3
    d2 = 6.0 * s * s + 3.0 * c3 * s + c2
    d1 = 4.0 * s**3 + 3.0 * c3 * s * s + 2.0 * c2 * s + c1
    d0 = s**4 + c3 * s**3 + c2 * s * s + c1 * s + c0
    if d3 <= 0.0 or d2 <= 0.0 or d1 <= 0.0 or d0 <= 0.0:
        return False
    if d3 * d2 - d1 <= 0.0:
        return False
    return d3 * d2 * d1 - d1 * d1 - d3 * d3 * d0 > 0.0


@njit(cache=True)
def spectral_abscissa(A: Array) -> float:
    """max Re lambda of A = [[0, I], [J1, J2]] (row-major 4x4), 1/s, by Routh-Hurwitz bisection."""
    p, q, a, b = A[8], A[9], A[10], A[11]
    r, s, c, d = A[12], A[13], A[14], A[15]
    # det(lambda^2 I - lambda J2 - J1) = lambda^4 + c3 lambda^3 + c2 lambda^2 + c1 lambda + c0
    c3 = -(a + d)
    c2 = a * d - b * c - p - s
    c1 = a * s + p * d - b * r - q * c
    c0 = p * s - q * r
    R: float = 1.0 + max(abs(c3), abs(c2), abs(c1), abs(c0))    # Cauchy bound on |lambda|
    lo, hi = -R, R
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _hurwitz_after_shift(c3, c2, c1, c0, mid):
            hi = mid
        else:
            lo = mid
    return hi


@njit(cache=True)
def _kronecker_system(A: Array, Q: Array, M: Array) -> None:
    """Fill M (16x17) with A^T V + V A = -Q in the unknowns V[k, l] at index 4 k + l."""
    n = 4
    for i in range(16):
        for j in range(17):
            M[i, j] = 0.0
    # equation (i, j): sum_k A[k,i] V[k,j] + V[i,k] A[k,j] = -Q[i,j]
    for i in range(n):
        for j in range(n):
            row = n * i + j
            for k in range(n):
                M[row, n * k + j] += A[n * k + i]
                M[row, n * i + k] += A[n * k + j]
            M[row, 16] = -Q[i] if i == j else 0.0


@njit(cache=True)
def _eliminate(M: Array) -> bool:
    """Gaussian elimination of M (16x17) to upper triangular, partial pivoting; False if singular."""
    for col in range(16):
        piv = col
        big = abs(M[col, col])
        for r in range(col + 1, 16):
            if abs(M[r, col]) > big:
                big = abs(M[r, col])
                piv = r
        if big < 1e-300:
            return False
        if piv != col:
            for j in range(17):
                t = M[col, j]
                M[col, j] = M[piv, j]
                M[piv, j] = t
        inv = 1.0 / M[col, col]
        for r in range(col + 1, 16):
            f = M[r, col] * inv
            if f != 0.0:
                for j in range(col, 17):
                    M[r, j] -= f * M[col, j]
    return True


@njit(cache=True)
def _back_substitute_symmetric(M: Array, V: Array) -> None:
    """V (16) from the triangular M, then symmetrised."""
    n = 4
    for row in range(15, -1, -1):
        acc = M[row, 16]
        for j in range(row + 1, 16):
            acc -= M[row, j] * V[j]
        V[row] = acc / M[row, row]
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (V[n * i + j] + V[n * j + i])
            V[n * i + j] = m
            V[n * j + i] = m


@njit(cache=True)
def lyapunov(A: Array, Q: Array, V: Array, M: Array) -> bool:
    """Solve A^T V + V A = -Q (4x4 row-major A, Q diagonal as 4 entries) into V (16) in place.

    Kronecker form with the 16x17 work matrix M, Gaussian elimination with partial pivoting.
    Returns False when the system is singular.
    """
    _kronecker_system(A, Q, M)
    if not _eliminate(M):
        return False
    _back_substitute_symmetric(M, V)
    return True


@njit(cache=True)
def design(co: Array, th_t: float, th_s: float, w_t: float, w_s: float, M_k: float, K: float, B: float,
           margin: float, Q: Array, P: Array, A: Array, V: Array, M: Array, vpb: Array) -> float:
    """Steps 1-3 of the module docstring; writes V P b into ``vpb`` (4). Returns the shift used, 1/s."""
    b3, b4 = _linearise(co, th_t, th_s, w_t, w_s, M_k, A)
    # eq. 7: A = A_m - b_m w with w = (K, -K, B, -B); b_m = (0, 0, b3, b4)
    A[8] -= b3 * K
    A[9] += b3 * K
    A[10] -= b3 * B
    A[11] += b3 * B
    A[12] -= b4 * K
    A[13] += b4 * K
    A[14] -= b4 * B
    A[15] += b4 * B
    shift = 0.0
    alpha = spectral_abscissa(A)
    if alpha > -margin:
        shift = alpha + margin
        for i in range(4):
            A[5 * i] -= shift
    if not lyapunov(A, Q, V, M):
        for i in range(4):
            vpb[i] = 0.0
        return shift
    for i in range(4):                               # V P b, P diagonal, b = (0, 0, b3, b4)
        vpb[i] = V[4 * i + 2] * P[2] * b3 + V[4 * i + 3] * P[3] * b4
    return shift


def chain_array(k: dynamics.ChainCoeffs) -> Array:
    """`dynamics.ChainCoeffs` as the float64 array the kernels take."""
    return np.array([k.M_tt, k.M_ss, k.c, k.g_t, k.g_s, k.L_t, k.L_s, k.g], dtype=np.float64)


class CompiledHumrac:
    """HuMRAC parameters and reference models compiled for the tick."""

    __slots__ = ("Gamma", "Gamma_sw", "P", "Q", "b_div", "co_stance", "co_swing", "enabled_sign", "fade_band_deg",
                 "fade_per_tick", "gamma_lp", "k_u0", "k_u_max", "leak", "margin", "ref_derivative", "ref_lp", "relin",
                 "stance_only", "use_given")

    def __init__(self, params: HumracParams, dt_s: float):
        stance = dynamics.winter_leg(params.height_m, params.mass_kg, phase="stance", with_hat=True)
        swing = dynamics.winter_leg(params.height_m, params.mass_kg, phase="swing")
        self.co_stance = chain_array(dynamics.stance_coeffs(stance))
        self.co_swing = chain_array(dynamics.swing_coeffs(swing))
        self.Gamma = float(params.Gamma)
        self.Gamma_sw = float(params.Gamma if params.Gamma_swing is None else params.Gamma_swing)
        self.P = np.array(params.P_diag, dtype=np.float64)
        self.Q = np.array(params.Q_diag, dtype=np.float64)
        self.k_u0 = tuple(float(k) for k in params.k_u0)
        self.k_u_max = float(params.k_u_max)
        self.leak = float(params.leakage_per_s) * dt_s
        self.margin = float(params.shift_margin_per_s)
        self.relin = int(params.relinearise_ticks)
        self.fade_per_tick = dt_s / float(params.fade_s)
        self.fade_band_deg = float(params.fade_band_deg)
        self.gamma_lp = 1.0 if params.gamma_s == 0 else min(1.0, dt_s / params.gamma_s)
        self.enabled_sign = -1.0 if params.sign_convention == "eq9" else 1.0
        self.b_div = params.neurimp_damping == "quasi_static"
        self.use_given = params.reference == "given"
        self.stance_only = params.phases == "stance_only"
        self.ref_derivative = params.reference_velocity == "derivative"
        self.ref_lp = min(1.0, dt_s / params.reference_lp_s)
        # compile (or load from the cache) before any tick
        design(self.co_stance, 1.6, 1.5, 0.0, 0.0, 0.0, 100.0, 1.0, self.margin, self.Q, self.P,
               np.zeros(16), np.zeros(16), np.zeros((16, 17)), np.zeros(4))


class HumracState:
    """Estimates, fading weights and kernel buffers; preallocated."""

    __slots__ = ("A", "M", "V", "k", "k_sw", "on", "stance", "tau_lp", "ticks", "vpb", "vpb_sw", "f_st")

    def __init__(self, ch: CompiledHumrac, stance: bool = True, on: bool = False):
        self.k = list(ch.k_u0)          # stance estimate k_u-hat^st, Nm/rad
        self.k_sw = list(ch.k_u0)       # swing estimate k_u-hat^sw
        self.vpb = np.zeros(4)
        self.vpb_sw = np.zeros(4)
        self.A = np.zeros(16)
        self.V = np.zeros(16)
        self.M = np.zeros((16, 17))
        self.on = 1.0 if on else 0.0    # on/off fade weight, 0..1
        stance = stance or ch.stance_only
        self.f_st = 1.0 if stance else 0.0   # eq. 16 stance weight f_1
        self.stance = stance            # phase the fade last completed into
        self.tau_lp = 0.0
        self.ticks = 0

    def reset(self, ch: CompiledHumrac) -> None:
        """Forget the estimates (switched off, or a fresh start)."""
        for i in range(4):
            self.k[i] = ch.k_u0[i]
            self.k_sw[i] = ch.k_u0[i]
        self.tau_lp = 0.0
        self.ticks = 0


def closing_gains(g: Gains, neurimp: bool, divide_b: bool = False) -> tuple[float, float]:
    """Impedance (K, B) per radian that closes the reference model (eq. 7), Nm/rad and Nms/rad.

    NeurImp: K = (k_i + k_MS) / (1 - k_GTO), its static stiffness (exact at zero frequency,
    delay and activation included). B = b_i + b_MS, or with ``divide_b`` the quasi-static
    (b_i + b_MS) / (1 - k_GTO), which is exact only with delay and activation left out; with
    them NeurImp's low-frequency damping is lower than both, even negative
    (option ``neurimp_damping``, docs/humrac.md; both checked by simulating eq. 2-4 in
    tests/controller/law/test_humrac.py).
    """
    if neurimp:
        f = 1.0 / (1.0 - g[6])
        return (g[2] + g[4]) * f / RAD_PER_DEG, (g[3] + g[5]) * (f if divide_b else 1.0) / RAD_PER_DEG
    return g[0] / RAD_PER_DEG, g[1] / RAD_PER_DEG


def _adapt(k: list[float], vpb: Array, x0: float, x1: float, x2: float, x3: float, eK: float, deK: float,
           ch: CompiledHumrac, gain: float, tau_max_nm: float) -> float:
    """One Euler step of eq. 14 on ``k`` in place; returns the model's moment sign * k^T x, Nm.

    Anti-windup: a step that would push the moment further beyond ``tau_max_nm`` is not taken.
    """
    g = gain * (eK * float(vpb[1]) + deK * float(vpb[3]))      # Gamma dt e^T V P b, e = (0, eK, 0, deK)
    leak = ch.leak
    kmax = ch.k_u_max
    sign = ch.enabled_sign
    old = sign * (k[0] * x0 + k[1] * x1 + k[2] * x2 + k[3] * x3)
    k0 = k[0] - g * x0 - leak * k[0]
    k1 = k[1] - g * x1 - leak * k[1]
    k2 = k[2] - g * x2 - leak * k[2]
    k3 = k[3] - g * x3 - leak * k[3]
    k0 = kmax if k0 > kmax else (-kmax if k0 < -kmax else k0)
    k1 = kmax if k1 > kmax else (-kmax if k1 < -kmax else k1)
    k2 = kmax if k2 > kmax else (-kmax if k2 < -kmax else k2)
    k3 = kmax if k3 > kmax else (-kmax if k3 < -kmax else k3)
    new = sign * (k0 * x0 + k1 * x1 + k2 * x2 + k3 * x3)
    if not math.isfinite(new):
        return old
    if abs(new) > tau_max_nm and abs(new) > abs(old):
        # take only the part of the step that reaches the bound
        a = ((tau_max_nm if new > 0.0 else -tau_max_nm) - old) / (new - old) if abs(old) < tau_max_nm else 0.0
        k0 = k[0] + a * (k0 - k[0])
        k1 = k[1] + a * (k1 - k[1])
        k2 = k[2] + a * (k2 - k[2])
        k3 = k[3] + a * (k3 - k[3])
        new = sign * (k0 * x0 + k1 * x1 + k2 * x2 + k3 * x3)
    k[0], k[1], k[2], k[3] = k0, k1, k2, k3
    return new


def _stance_weight(theta_tr_deg: float, band_deg: float, theta_K_deg: float) -> float:
    """f_1 of eq. 16: 1 below theta_tr - band, 0 above theta_tr + band, linear between."""
    f = (theta_tr_deg + band_deg - theta_K_deg) / (2.0 * band_deg)
    return 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)


def _switch_fade(hs: HumracState, ch: CompiledHumrac, target: float, gait_state: int) -> float:
    """Move the on/off weight one tick toward ``target`` (over fade_s); returns it."""
    on = hs.on
    if on == 0.0:           # inactive: follow the gait so a switch-on starts in the right phase
        hs.stance = ch.stance_only or gait_state <= 2
        hs.f_st = 1.0 if hs.stance else 0.0
    if target > on:
        on = min(1.0, on + ch.fade_per_tick)
    elif target < on:
        on = max(0.0, on - ch.fade_per_tick)
    hs.on = on
    return on


def _stance_fade(hs: HumracState, ch: CompiledHumrac, gait_state: int, theta_K_deg: float,
                 theta_st_sw_deg: float, theta_sw_st_deg: float) -> None:
    """Eq. 16: the stance weight f_1, linear over +-band around the transition angle; the
    estimate of the phase faded in is reset at the start of each fade."""
    band = ch.fade_band_deg
    if hs.stance:
        if (gait_state == 2 or gait_state == 3) and theta_K_deg > theta_st_sw_deg - band:
            f = _stance_weight(theta_st_sw_deg, band, theta_K_deg)
            if hs.f_st == 1.0 and f < 1.0:
                for i in range(4):
                    hs.k_sw[i] = ch.k_u0[i]
            hs.f_st = f
            if f == 0.0:
                hs.stance = False
        else:
            hs.f_st = 1.0
    elif (gait_state == 4 or gait_state == 1) and theta_K_deg < theta_sw_st_deg + band:
        f = _stance_weight(theta_sw_st_deg, band, theta_K_deg)
        if hs.f_st == 0.0 and f > 0.0:
            for i in range(4):
                hs.k[i] = ch.k_u0[i]
        hs.f_st = f
        if f == 1.0:
            hs.stance = True
    else:
        hs.f_st = 0.0


def update(hs: HumracState, ch: CompiledHumrac, enabled: bool, gait_state: int, g: Gains, neurimp: bool,
           theta_t_deg: float, dtheta_t_deg_s: float, theta_K_deg: float, dtheta_K_deg_s: float,
           ref_deg: float, dref_deg_s: float, tau_knee_nm: float, theta_st_sw_deg: float,
           theta_sw_st_deg: float, valid_inputs: bool, tau_a_max_nm: float, dt_s: float) -> tuple[float, int]:
    """One tick of HuMRAC; returns (tau_a in Nm before the safety bound, event flags).

    Parameters
    ----------
    enabled : bool
        The therapist's switch.
    gait_state : int
        FSM state after this tick's transition.
    g : tuple
        Gains of the current state (see `controller.law.TickConfig`), for the closing impedance.
    theta_t_deg, dtheta_t_deg_s : float
        Absolute angle and velocity of the residual thigh.
    theta_K_deg, dtheta_K_deg_s : float
        Knee angle and velocity, flexion positive.
    ref_deg, dref_deg_s : float
        Reference knee angle and velocity (theta_ref); NaN when unavailable.
    tau_knee_nm : float
        Knee torque of the operating point (impedance), flexion positive.
    theta_st_sw_deg, theta_sw_st_deg : float
        Transition angles of the stance->swing (exit of state 2) and swing->stance (exit of
        state 4) fades (eq. 16).
    valid_inputs : bool
        False when the thigh IMU is stale or not finite.
    """
    ok = (valid_inputs and math.isfinite(ref_deg) and math.isfinite(dref_deg_s)
          and math.isfinite(theta_t_deg) and math.isfinite(dtheta_t_deg_s))
    ev = _REFERENCE_INVALID if (enabled and not ok) else 0
    target = 1.0 if (enabled and ok) else 0.0
    on = _switch_fade(hs, ch, target, gait_state)
    if not ch.stance_only:
        _stance_fade(hs, ch, gait_state, theta_K_deg, theta_st_sw_deg, theta_sw_st_deg)

    if on == 0.0:
        if hs.ticks:
            hs.reset(ch)
        return 0.0, ev
    if target == 0.0:                                   # fading out: hold the last moment, adapt no more
        return on * hs.tau_lp, ev

    th_t = theta_t_deg * RAD_PER_DEG
    th_s = th_t - theta_K_deg * RAD_PER_DEG
    w_t = dtheta_t_deg_s * RAD_PER_DEG
    w_s = w_t - dtheta_K_deg_s * RAD_PER_DEG
    eK = (theta_K_deg - ref_deg) * RAD_PER_DEG
    deK = (dtheta_K_deg_s - dref_deg_s) * RAD_PER_DEG
    relin = hs.ticks % ch.relin == 0
    if relin:
        K, B = closing_gains(g, neurimp, ch.b_div)
    f_st = hs.f_st
    gain = ch.Gamma * on * dt_s             # switching on ramps Gamma in over fade_s
    gain_sw = ch.Gamma_sw * on * dt_s
    tau = 0.0
    if f_st > 0.0:
        if relin:
            design(ch.co_stance, th_t, th_s, w_t, w_s, -tau_knee_nm, K, B, ch.margin, ch.Q, ch.P,
                   hs.A, hs.V, hs.M, hs.vpb)
        tau += f_st * _adapt(hs.k, hs.vpb, th_t, th_s, w_t, w_s, eK, deK, ch, gain, tau_a_max_nm)
    if f_st < 1.0:
        if relin:
            design(ch.co_swing, th_t, th_s, w_t, w_s, -tau_knee_nm, K, B, ch.margin, ch.Q, ch.P,
                   hs.A, hs.V, hs.M, hs.vpb_sw)
        tau += (1.0 - f_st) * _adapt(hs.k_sw, hs.vpb_sw, th_t, th_s, w_t, w_s, eK, deK, ch, gain_sw, tau_a_max_nm)
    if on < 1.0:
        # fading in: Gamma ramps with the weight and the initial estimate's moment is faded in,
        # so tau_a starts at 0 and nothing winds up while the weight rises
        k0 = ch.k_u0
        tau -= (1.0 - on) * ch.enabled_sign * (k0[0] * th_t + k0[1] * th_s + k0[2] * w_t + k0[3] * w_s)
    hs.tau_lp += ch.gamma_lp * (tau - hs.tau_lp)
    hs.ticks += 1
    return hs.tau_lp, ev
