"""The two impedance models of Sec. II-A: ViscImp (eq. 1) and NeurImp (eq. 2-4).

Both map the knee angle theta (deg) and velocity dtheta (deg/s) to a flexion-positive knee
torque (Nm) with the gains of the current FSM state, given per degree as in Table I. A gains
tuple is ``(K, B, k_i, b_i, k_MS, b_MS, k_GTO, theta_set)``; see `controller.law`.

NeurImp keeps state: a delay line of T_d = 40 ms at the loop rate for theta, dtheta and
tau_NIM, and the second-order activation dynamics (omega_n = 4.4 pi rad/s, damping 0.7)
discretised exactly for a zero-order-held input (matrix exponential of the augmented system,
computed once in `activation_zoh`). The excitation of a tick is held over the period that
ends at that tick, so the filter adds no sample of delay beyond T_d.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from scipy.linalg import expm

K, B, K_I, B_I, K_MS, B_MS, K_GTO, THETA_SET = range(8)
#: The gains of one gait state, indexed by the names above.
Gains = tuple[float, float, float, float, float, float, float, float]
#: `activation_zoh`'s ``(a11, a12, a21, a22, b1, b2)``.
Activation = tuple[float, float, float, float, float, float]


def viscimp(g: Gains, theta_deg: float, dtheta_deg_s: float) -> float:
    """tau_VIM = K (theta_set - theta) - B dtheta (eq. 1), Nm."""
    return g[K] * (g[THETA_SET] - theta_deg) - g[B] * dtheta_deg_s


@cache
def activation_zoh(wn_rad_s: float, zeta: float, dt_s: float) -> Activation:
    """Exact ZOH discretisation of h_act = wn^2 / (s^2 + 2 zeta wn s + wn^2).

    Returns ``(a11, a12, a21, a22, b1, b2)`` of x[k+1] = Ad x[k] + bd u[k] with x = (a, da/dt).
    """
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -wn_rad_s**2
    m[1, 1] = -2.0 * zeta * wn_rad_s
    m[1, 2] = wn_rad_s**2
    e = expm(m * dt_s)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]),
            float(e[0, 2]), float(e[1, 2]))


class NeurImpState:
    """Delay line and activation state of NeurImp; preallocated, updated in place."""

    __slots__ = ("n", "i", "theta", "dtheta", "tau", "x1", "x2")

    def __init__(self, delay_ticks: int, theta_deg: float = 0.0) -> None:
        self.n = max(1, delay_ticks)
        self.i = 0
        self.theta = [theta_deg] * self.n
        self.dtheta = [0.0] * self.n
        self.tau = [0.0] * self.n
        self.x1 = 0.0
        self.x2 = 0.0

    def reset(self, theta_deg: float) -> None:
        """Fill the delay line with a resting knee at ``theta_deg`` and zero activation."""
        for j in range(self.n):
            self.theta[j] = theta_deg
            self.dtheta[j] = 0.0
            self.tau[j] = 0.0
        self.i = 0
        self.x1 = 0.0
        self.x2 = 0.0


def neurimp(st: NeurImpState, g: Gains, act: Activation, theta_deg: float, dtheta_deg_s: float) -> float:
    """Advance NeurImp by one tick and return tau_NIM = tau_i + tau_r (eq. 2-4), Nm.

    ``act`` is the tuple of `activation_zoh`.
    """
    i = st.i
    theta_d = st.theta[i]          # theta(t - T_d)
    # eq. 4, the excitation, then the activation dynamics
    u = g[K_MS] * (g[THETA_SET] - theta_d) - g[B_MS] * st.dtheta[i] + g[K_GTO] * st.tau[i]
    x1 = act[0] * st.x1 + act[1] * st.x2 + act[4] * u
    x2 = act[2] * st.x1 + act[3] * st.x2 + act[5] * u
    st.x1 = x1
    st.x2 = x2
    tau = g[K_I] * (g[THETA_SET] - theta_deg) - g[B_I] * dtheta_deg_s + x1   # eq. 3 + eq. 2
    if not math.isfinite(tau):
        tau = 0.0
        st.reset(theta_deg if math.isfinite(theta_deg) else 0.0)
        return tau
    st.theta[i] = theta_deg
    st.dtheta[i] = dtheta_deg_s
    st.tau[i] = tau
    i += 1
    st.i = 0 if i == st.n else i
    return tau
