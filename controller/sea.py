"""The series-elastic actuator (SEA) of the ANGELAA knee: its constants, its physics, the PI torque loop on it.

Shared by the hardware (`controller.hw`: the profile's constants, the host's torque loop in
`controller.hw.angelaa`, the emulated board) and the virtual patient (`controller.sim.patient`,
whose knee is driven through the same SEA and loop), so neither package imports the other for it.

- `Actuator`, `TorqueLoop`: the validated constants and gains (sections of the hardware profile).
- `SeriesElasticActuator`: motor, gear and spring driving a joint of prescribed motion.
- `TorqueLoopPI`: the PI controller on the measured spring torque, output a motor current.
- `default_actuator`, `default_torque_loop`: plausible constants and gains for emulation.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Actuator(_Frozen):
    """Series-elastic actuator constants (Pfeifer et al. 2015 values are not public: measure them)."""

    motor_inertia_kg_m2: float = Field(gt=0, le=1e-2, description="rotor inertia at the motor shaft, kg m^2")
    gear_ratio: float = Field(gt=1, le=1000, description="motor angle / spring-input angle, -")
    spring_stiffness_nm_rad: float = Field(gt=0, le=10000,
                                           description="spring stiffness at the joint, Nm/rad")
    torque_constant_nm_a: float = Field(gt=0, le=1, description="motor torque constant, Nm/A")
    current_limit_a: float = Field(gt=0, le=30, description="motor current limit, A, (0, 30]")
    motor_counts_per_rev: int = Field(gt=0, le=1 << 24, description="motor encoder counts per motor turn")

    @property
    def torque_limit_nm(self) -> float:
        """Largest joint torque the current limit allows, Nm."""
        return self.current_limit_a * self.torque_constant_nm_a * self.gear_ratio


class TorqueLoop(_Frozen):
    """PI torque controller on the measured SEA torque (Fig. 1, inner loop), at the tick rate."""

    kp_a_nm: float = Field(ge=0, le=10, description="proportional gain, A per Nm of torque error")
    ki_a_nm_s: float = Field(ge=0, le=1000, description="integral gain, A per Nm s of torque error")
    kd_a_s_nm: float = Field(default=0.0, ge=0, le=1,
                             description="damping on the measured torque rate, A s/Nm (0: pure PI)")
    feedforward: float = Field(default=1.0, ge=0, le=1.5,
                               description="share of tau_d / (k_t N) added as current feed-forward, -")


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


def default_actuator() -> Actuator:
    """Plausible SEA constants for emulation only (the real ones come from the actuator's datasheet)."""
    return Actuator(motor_inertia_kg_m2=1.0e-5, gear_ratio=100.0, spring_stiffness_nm_rad=300.0,
                    torque_constant_nm_a=0.03, current_limit_a=20.0, motor_counts_per_rev=4096)


def default_torque_loop() -> TorqueLoop:
    """Gains tuned on the emulated SEA of `default_actuator` (tests/controller/hw/test_angelaa.py).

    With exact feed-forward the integral only corrects model error, so it is kept slow: a
    faster one winds up during the rise and overshoots. The motor-spring mode of this
    actuator is lightly damped (about 9 Hz, damping ratio 0.2), so a pure PI (kd = 0) rings;
    the damping term on the measured torque rate settles it.
    """
    return TorqueLoop(kp_a_nm=0.2, ki_a_nm_s=0.5, kd_a_s_nm=0.012, feedforward=1.0)
