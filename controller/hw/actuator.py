"""The series-elastic actuator: its physics (`SeriesElasticActuator`, for the emulated board and the
virtual patient) and the host's PI torque loop on it (`TorqueLoopPI`, for the ANGELAA plant and
the patient).
"""

from __future__ import annotations

import math

from .profile import Actuator, TorqueLoop


class SeriesElasticActuator:
    """Motor (inertia, viscous loss) -> gear -> torsion spring -> the joint (prescribed motion).

    ``tau_spring = k (theta_m / N - theta_j)`` acts on the joint, flexion positive;
    ``J_m dw_m/dt = k_t i - tau_spring / N - b_m w_m``, integrated semi-implicitly.
    """

    def __init__(self, act: Actuator, motor_damping_nms_rad: float = 2.0e-4):
        self.act = act
        self.b_m = motor_damping_nms_rad
        self.theta_m_rad = 0.0
        self.omega_m_rad_s = 0.0
        self.current_a = 0.0

    def reset(self, theta_j_rad: float) -> None:
        """Spring relaxed at joint angle ``theta_j_rad``, motor at rest."""
        self.theta_m_rad = theta_j_rad * self.act.gear_ratio
        self.omega_m_rad_s = 0.0

    def spring_torque_nm(self, theta_j_rad: float) -> float:
        """Joint torque of the spring, Nm."""
        return self.act.spring_stiffness_nm_rad * (self.theta_m_rad / self.act.gear_ratio - theta_j_rad)

    def step(self, dt_s: float, current_a: float, theta_j_rad: float) -> None:
        a = self.act
        i = max(-a.current_limit_a, min(a.current_limit_a, current_a))
        self.current_a = i
        tau_m = a.torque_constant_nm_a * i - self.spring_torque_nm(theta_j_rad) / a.gear_ratio
        self.omega_m_rad_s += dt_s * (tau_m - self.b_m * self.omega_m_rad_s) / a.motor_inertia_kg_m2
        self.theta_m_rad += dt_s * self.omega_m_rad_s

    def advance(self, dt_s: float, n: int, current_a: float, theta_j_rad: float, omega_j_rad_s: float) -> float:
        """``n`` `step` s of ``dt_s`` against the joint extrapolated with its velocity; their mean spring torque, Nm.

        The same arithmetic as ``n`` calls of `step` and `spring_torque_nm` (bit for bit), with the
        constants bound once: the virtual patient's 1 ms knee update.
        """
        a = self.act
        lim, kt, N, k, J, b = (a.current_limit_a, a.torque_constant_nm_a, a.gear_ratio, a.spring_stiffness_nm_rad,
                               a.motor_inertia_kg_m2, self.b_m)
        i = max(-lim, min(lim, current_a))
        self.current_a = i
        th_m, w_m = self.theta_m_rad, self.omega_m_rad_s
        acc = 0.0
        for j in range(1, n + 1):
            th_j = theta_j_rad + omega_j_rad_s * (j * dt_s)
            tau_m = kt * i - k * (th_m / N - th_j) / N
            w_m += dt_s * (tau_m - b * w_m) / J
            th_m += dt_s * w_m
            acc += k * (th_m / N - th_j)
        self.theta_m_rad, self.omega_m_rad_s = th_m, w_m
        return acc / n


class TorqueLoopPI:
    """PI torque controller on the measured SEA torque, output a motor current (A).

    ``i = ff tau_d / (k_t N) + kp e + integral - kd dtau/dt``, ``e = tau_d - tau``, clamped
    to the current limit. Anti-windup by conditional integration: the integral only grows
    while the output is unsaturated or the error drives it back out of saturation, and is
    itself bounded by the current limit. ``kd`` damps the lightly damped motor-spring mode
    (derivative on the measurement, so a torque step does not kick); 0 gives a pure PI.
    """

    __slots__ = ("kp", "ki", "kd", "ff", "gain_nm_a", "limit_a", "integral_a", "_tau_prev",
                 "output_a", "saturated")

    def __init__(self, gains: TorqueLoop, actuator: Actuator):
        self.kp = gains.kp_a_nm
        self.ki = gains.ki_a_nm_s
        self.kd = gains.kd_a_s_nm
        self.ff = gains.feedforward
        self.gain_nm_a = actuator.torque_constant_nm_a * actuator.gear_ratio
        self.limit_a = actuator.current_limit_a
        self.reset()

    def reset(self) -> None:
        """Forget the integral and the derivative history (on leaving torque mode)."""
        self.integral_a = 0.0
        self._tau_prev = math.nan
        self.output_a = 0.0
        self.saturated = False

    def update(self, tau_d_nm: float, tau_nm: float, dt_s: float) -> float:
        """One controller step on a fresh torque sample; returns the current setpoint, A."""
        if not (math.isfinite(tau_d_nm) and math.isfinite(tau_nm)) or dt_s <= 0:
            self.reset()
            return 0.0
        e = tau_d_nm - tau_nm
        dtau = 0.0 if self._tau_prev != self._tau_prev else (tau_nm - self._tau_prev) / dt_s
        self._tau_prev = tau_nm
        lim = self.limit_a
        u = self.ff * tau_d_nm / self.gain_nm_a + self.kp * e + self.integral_a - self.kd * dtau
        out = lim if u > lim else -lim if u < -lim else u
        if out == u or (u > out and e < 0) or (u < out and e > 0):
            integral = self.integral_a + self.ki * e * dt_s
            self.integral_a = lim if integral > lim else -lim if integral < -lim else integral
        self.saturated = out != u
        self.output_a = out
        return out
