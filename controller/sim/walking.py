"""The walking simulator: a `Plant` that walks a prosthetic leg continuously on real gait data.

Prosthetic stance runs on model (c) of Fig. 2 (double inverted pendulum on the ankle pivot,
Winter's feed-forward hip force and moment scaled by body mass, the hip held on its measured
path), swing on model (a) with the residual-limb thigh following the data and the prosthetic
shank free; the switch happens at the data's toe-off and heel strike. The sound leg is played
back from the same data half a stride apart. The knee torque of every `write` drives the next
1 ms RK4 step (`controller.sim.kernels`, compiled with numba, cached, warmed in `start`).

Stride timing follows the walking speed through Schwartz et al. (2008): dimensionless speed
v* = v / sqrt(g L) with L = 0.530 H (trochanter height, Winter Fig. 4.1) gives the
dimensionless cadence and the foot-off (stance fraction) by linear interpolation between the
speed bands; ``cadence_steps_min`` overrides the cadence. Optional stride-to-stride
variability (stride time, Gaussian, coefficient of variation ``stride_cv``) and sensor noise
(Gaussian, on angles and rates) are seeded: the plant is deterministic for a seed.

Frames are the hardware's: encoder knee angle and velocity, IMU-like absolute thigh angle and
rate (gyro), sound-leg thigh and shank, the commanded torque as the measured joint torque,
heel strike and toe-off events, and the data's knee angle as the reference (``theta_phys``).
`SensorFrame` has no accelerometer fields yet, so no accelerations are produced.

This is the "replay" simulator (the human's thigh is the data's, so the human cannot react to
the prosthesis); the default simulator is the closed-loop virtual patient,
`controller.sim.patient`. Why Table I does not cycle on this replay, measured: docs/simulator.md
("The replay simulator").
"""

from __future__ import annotations

import csv
import math
from functools import cache
from importlib import resources

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..law.dynamics import ProsthesisParams, stance_coeffs, swing_coeffs, winter_leg
from ..law.frames import Command, SensorFrame
from ..units import G_M_S2, RAD_PER_DEG
from . import kernels as K
from .gait import stride_table
from .noise import SensorNoise
from .stance import HipHold


class WalkingOptions(BaseModel):
    """Parameters of the walking simulator."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    height_m: float = Field(default=1.80, gt=1.0, le=2.3, description="body height, m")
    mass_kg: float = Field(default=85.0, gt=30, le=200, description="body mass, kg")
    speed_m_s: float = Field(default=0.75, gt=0.2, le=2.5, description="walking speed, m/s (paper: 2.7 km/h)")
    cadence_steps_min: float | None = Field(
        default=None, gt=30, le=200, description="cadence, steps/min (None: from the speed, Schwartz 2008)")
    stance_fraction: float | None = Field(
        default=None, gt=0.4, lt=0.8, description="stance share of the stride (None: from the speed)")
    stride_cv: float = Field(default=0.0, ge=0, le=0.1, description="stride-time coefficient of variation")
    noise_angle_deg: float = Field(default=0.0, ge=0, le=5, description="sensor noise on angles, deg (1 sd)")
    noise_rate_deg_s: float = Field(default=0.0, ge=0, le=50, description="sensor noise on rates, deg/s (1 sd)")
    seed: int = Field(default=0, ge=0, description="seed of variability and noise")
    hip_hold: HipHold = Field(default_factory=lambda: HipHold(axes="xy", k_n_m=20_000.0, b_ns_m=2_000.0),
                              description="stance hip holding; xy by default (see WalkingSim)")
    thigh_blend_s: float = Field(default=0.05, gt=0, le=0.5,
                                 description="time constant of the swing thigh's return to the data, s")
    ankle_moment: bool = Field(
        default=True, description="the prosthetic foot's roll-over supplies Winter's ankle moment in stance")
    prosthesis: ProsthesisParams = Field(default_factory=ProsthesisParams)
    knee_stop_min_deg: float = Field(
        default=-7.0, ge=-30, le=5, description="mechanical hyperextension stop, deg (outside the software walls)")
    knee_stop_max_deg: float = Field(default=120.0, ge=60, le=170, description="mechanical flexion stop, deg")
    knee_stop_nm_deg: float = Field(default=20.0, ge=0, le=200, description="stiffness beyond a stop, Nm/deg")
    knee_stop_nms_deg: float = Field(default=0.5, ge=0, le=10, description="damping beyond a stop, Nms/deg")
    dt_s: float = Field(default=0.001, gt=0, le=0.005, description="plant step, s")
    provide_reference: bool = Field(default=True, description="put the data's knee angle in the frame")


@cache
def _schwartz_bands() -> list[tuple[float, float, float]]:
    """(dimensionless speed, dimensionless cadence, foot-off fraction) per band, slowest first."""
    text = resources.files("controller.sim").joinpath("data/schwartz2008_speed_groups_and_events.csv").read_text()
    rows = list(csv.DictReader(text.splitlines()))

    def val(kind, prefix, band):
        return next(float(r["mean"]) for r in rows
                    if r["kind"] == kind and r["parameter"].startswith(prefix) and r["speed_group"] == band)
    return [(val("anova_descriptive", "Dimensionless Speed", b), val("anova_descriptive", "Dimensionless Cadence", b),
             val("cycle_event", "Ipsilateral Foot Off", b)) for b in ("VerySlow", "Slow", "Free", "Fast", "VeryFast")]


def stride_timing(opt: WalkingOptions) -> tuple[float, float]:
    """Stride duration (s) and stance fraction for the options (see the module docstring)."""
    L = 0.530 * opt.height_m
    v_star = opt.speed_m_s / math.sqrt(G_M_S2 * L)
    bands = _schwartz_bands()
    vs = [b[0] for b in bands]
    cad_star = float(np.interp(v_star, vs, [b[1] for b in bands]))
    sigma = float(np.interp(v_star, vs, [b[2] for b in bands]))
    steps_s = cad_star * math.sqrt(G_M_S2 / L)
    if opt.cadence_steps_min is not None:
        steps_s = opt.cadence_steps_min / 60.0
    if opt.stance_fraction is not None:
        sigma = opt.stance_fraction
    return 2.0 / steps_s, sigma


class WalkingSim:
    """Continuous walking on the leg models of Fig. 2 (a `controller.runtime.plant.Plant`).

    The hip is held in both axes in stance by default: unlike the single paper stance (where
    only x is held, gains x 5), the dashboard runs the patient's unscaled gains, under which a
    purely feed-forward ~1 BW vertical hip load buckles the knee (measured: docs/simulator.md);
    a walking user carries that load on the hip and the sound leg as the knee yields.
    Pass ``hip_hold=HipHold(axes="x")`` for the paper's stance plant.

    Parameters
    ----------
    options : WalkingOptions
    """

    kind = "sim"

    def __init__(self, options: WalkingOptions | None = None):
        self.options = opt = options or WalkingOptions()
        self.stride_s, self.sigma = stride_timing(opt)
        st = stride_table()
        self._tab = np.ascontiguousarray(np.column_stack(
            [st.columns[c] for c in K.COLUMNS]))
        p = np.zeros(K.P_SIZE)
        p[K.P_ST:K.P_ST + 8] = stance_coeffs(winter_leg(opt.height_m, opt.mass_kg, phase="stance",
                                                        prosthesis=opt.prosthesis))
        p[K.P_SW:K.P_SW + 8] = swing_coeffs(winter_leg(opt.height_m, opt.mass_kg, phase="swing",
                                                       prosthesis=opt.prosthesis))
        hold = opt.hip_hold
        on = hold.axes != "none"
        p[K.P_T_STRIDE], p[K.P_SIGMA], p[K.P_SIGMA_W] = self.stride_s, self.sigma, st.stance_fraction
        p[K.P_MASS] = opt.mass_kg
        p[K.P_KX], p[K.P_BX] = (hold.k_n_m, hold.b_ns_m) if on else (0.0, 0.0)
        p[K.P_KY], p[K.P_BY] = (hold.k_n_m, hold.b_ns_m) if hold.axes == "xy" else (0.0, 0.0)
        p[K.P_TAU_OFF], p[K.P_DT] = opt.thigh_blend_s, opt.dt_s
        p[K.P_ANKLE] = 1.0 if opt.ankle_moment else 0.0
        p[K.P_STOP_MIN], p[K.P_STOP_MAX] = opt.knee_stop_min_deg * RAD_PER_DEG, opt.knee_stop_max_deg * RAD_PER_DEG
        p[K.P_STOP_K], p[K.P_STOP_B] = opt.knee_stop_nm_deg / RAD_PER_DEG, opt.knee_stop_nms_deg / RAD_PER_DEG
        self._p = p
        self._x = np.zeros(K.X_SIZE)
        self._frame = SensorFrame()
        self._dt_ns = round(opt.dt_s * 1e9)
        self._noise = opt.noise_angle_deg > 0 or opt.noise_rate_deg_s > 0
        self._tau_nm = 0.0
        self.reset()

    def reset(self) -> None:
        """Back to heel strike at t = 0 with the data's state (deterministic for the seed)."""
        x, tab = self._x, self._tab
        x[:] = 0.0
        x[K.X_TH_T], x[K.X_TH_S] = tab[0, K.C_TH_T], tab[0, K.C_TH_S]
        r = self._p[K.P_SIGMA_W] / (self._p[K.P_SIGMA] * self._p[K.P_T_STRIDE])
        x[K.X_W_T], x[K.X_W_S] = tab[0, K.C_W_T] * r, tab[0, K.C_W_S] * r
        x[K.X_EVENT] = K.EVENT_HEEL_STRIKE
        self._rng = np.random.default_rng(self.options.seed)
        self._p[K.P_T_STRIDE] = self._next_stride_s()
        self._t_ns = 0
        self._sensor_noise = SensorNoise(self._rng, self.options.noise_angle_deg, self.options.noise_rate_deg_s)
        self._tau_nm = 0.0
        K.outputs(x, self._p, tab)

    def _next_stride_s(self) -> float:
        cv = self.options.stride_cv
        return self.stride_s * (1.0 + cv * float(self._rng.standard_normal())) if cv > 0 else self.stride_s

    # -- Plant ----------------------------------------------------------------------------
    def start(self) -> None:
        """Compile or load the kernel (numba cache) and warm it, outside the 1 kHz loop."""
        x = self._x.copy()
        K.step(x, self._p, self._tab, 0.0)
        K.outputs(x, self._p, self._tab)

    def stop(self) -> None:
        """Nothing to release."""

    def read(self) -> SensorFrame:
        """This tick's frame (the same preallocated object every tick)."""
        # realtime: no allocation beyond float boxing (tolist of a 24-array)
        v = self._x.tolist()
        f = self._frame
        t_ns = self._t_ns
        f.t_ns = f.knee_t_ns = f.imu_t_ns = t_ns
        knee, dknee, thigh, dthigh = v[K.X_KNEE], v[K.X_DKNEE], v[K.X_THIGH], v[K.X_DTHIGH]
        if self._noise:
            knee, dknee, thigh, dthigh = self._sensor_noise.apply(knee, dknee, thigh, dthigh)
        f.knee_angle_deg, f.knee_velocity_deg_s = knee, dknee
        f.thigh_angle_deg, f.thigh_velocity_deg_s = thigh, dthigh
        f.knee_torque_nm = self._tau_nm
        f.sound_thigh_angle_deg, f.sound_thigh_velocity_deg_s = v[K.X_S_THIGH], v[K.X_S_DTHIGH]
        f.sound_shank_angle_deg, f.sound_shank_velocity_deg_s = v[K.X_S_SHANK], v[K.X_S_DSHANK]
        if self.options.provide_reference:
            f.reference_knee_angle_deg, f.reference_knee_velocity_deg_s = v[K.X_REF], v[K.X_DREF]
        ev = v[K.X_EVENT]
        f.heel_strike = ev == K.EVENT_HEEL_STRIKE
        f.toe_off = ev == K.EVENT_TOE_OFF
        return f

    def write(self, command: Command) -> None:
        """Apply the command's torque (flexion +) over the next step and advance the leg."""
        tau = command.knee_torque_nm
        if not math.isfinite(tau):
            tau = 0.0
        self._tau_nm = tau
        ev = K.step(self._x, self._p, self._tab, tau)
        self._t_ns += self._dt_ns
        if ev == K.EVENT_HEEL_STRIKE and self.options.stride_cv > 0:
            self._p[K.P_T_STRIDE] = self._next_stride_s()

    # -- inspection -----------------------------------------------------------------------
    @property
    def state(self) -> tuple[float, float, float, float]:
        """(theta_t, theta_s, omega_t, omega_s) in rad, rad/s."""
        x = self._x
        return float(x[K.X_TH_T]), float(x[K.X_TH_S]), float(x[K.X_W_T]), float(x[K.X_W_S])

    @property
    def in_stance(self) -> bool:
        """True in prosthetic stance."""
        return self._x[K.X_MODE] == 0.0
