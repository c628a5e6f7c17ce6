"""The series-elastic actuator of the knee board (motor, gear, spring)."""

from __future__ import annotations

from ..profile import Actuator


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
