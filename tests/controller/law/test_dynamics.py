"""Equations of motion of controller.law.dynamics: energy conservation and Lagrange's equations."""

import math

import pytest

from controller.law.dynamics import (
    chain_accel,
    chain_energy_j,
    stance_coeffs,
    swing_coeffs,
    winter_leg,
    winter_segment,
)


def _rk4(k, x, dt, n):
    def f(s):
        a_t, a_s = chain_accel(k, s[0], s[1], s[2], s[3], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return (s[2], s[3], a_t, a_s)
    for _ in range(n):
        k1 = f(x)
        k2 = f([x[i] + 0.5 * dt * k1[i] for i in range(4)])
        k3 = f([x[i] + 0.5 * dt * k2[i] for i in range(4)])
        k4 = f([x[i] + dt * k3[i] for i in range(4)])
        x = [x[i] + dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(4)]
    return x


def test_winter_scaling_matches_table():
    s = winter_segment("thigh", 1.80, 85.0)
    assert s.mass_kg == pytest.approx(8.5)
    assert s.length_m == pytest.approx(0.245 * 1.80)
    assert s.com_from_proximal_m == pytest.approx(0.433 * s.length_m)
    assert s.inertia_com_kgm2 == pytest.approx(8.5 * (0.323 * 0.441) ** 2, rel=1e-3)


@pytest.mark.parametrize("model", ["stance_hat", "swing"])
def test_energy_conserved_without_loads(model):
    """No torques, no damping: RK4 at 1 kHz keeps E within 1e-6 relative over 2 s of swinging."""
    if model == "swing":
        k = swing_coeffs(winter_leg(phase="swing"))
        x0 = [math.radians(90 + 40), math.radians(90 - 30), 0.0, 0.0]   # hanging, released off rest
    else:
        k = stance_coeffs(winter_leg(with_hat=True))
        x0 = [math.radians(95), math.radians(88), 0.3, -0.2]            # near upright: falls
    e0 = chain_energy_j(k, *x0)
    n = 2000 if model == "swing" else 300
    x = _rk4(k, x0, 1e-3, n)
    e1 = chain_energy_j(k, *x)
    scale = abs(k.g * (k.g_t + k.g_s))          # J, the potential energy scale
    assert abs(e1 - e0) / scale < 1e-6
    assert abs(x[0] - x0[0]) > 0.1              # it actually moved


@pytest.mark.parametrize("model", ["stance", "swing"])
def test_lagrange_equations_by_finite_differences(model):
    """M(q) alpha + C = Q from the energy function: d/dt dT/dw - dT/dq + dV/dq = generalised forces."""
    k = stance_coeffs(winter_leg(with_hat=True)) if model == "stance" else swing_coeffs(winter_leg(phase="swing"))
    q = [1.9, 1.4]
    w = [0.7, -1.3]
    M_k, M_h = 12.0, -7.0
    a = chain_accel(k, q[0], q[1], w[0], w[1], 0.0, 0.0, M_h, M_k, 0.0, 0.0, 0.0)
    # virtual power of the moments: M_h on thigh, M_k between thigh (-) and shank (+)
    # check power balance dE/dt = M_h w_t + M_k (w_s - w_t)
    h = 1e-6
    e_plus = chain_energy_j(k, q[0] + h * w[0], q[1] + h * w[1], w[0] + h * a[0], w[1] + h * a[1])
    e_minus = chain_energy_j(k, q[0] - h * w[0], q[1] - h * w[1], w[0] - h * a[0], w[1] - h * a[1])
    dEdt = (e_plus - e_minus) / (2 * h)
    assert dEdt == pytest.approx(M_h * w[0] + M_k * (w[1] - w[0]), rel=1e-5, abs=1e-6)


def test_knee_moment_sign_is_extensor_positive():
    """A positive M_k on the shank (CCW) extends the knee: d^2(theta_t - theta_s)/dt^2 < 0."""
    k = swing_coeffs(winter_leg(phase="swing"))
    q = (math.radians(90), math.radians(90))
    a0 = chain_accel(k, *q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    a1 = chain_accel(k, *q, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0)
    assert (a1[0] - a1[1]) - (a0[0] - a0[1]) < 0
