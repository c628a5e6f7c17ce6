"""The paper's stance simulation (Sec. III-A, Fig. 2c): one prosthetic stance phase.

Plant: double inverted pendulum on an ankle pivot (`controller.law.dynamics`, model c), driven at
the hip by a physiological hip force and moment (feed-forward, time-normalised to the stance
duration, scaled by body mass), with the knee moment M_k = -(tau + tau_pert) from the
controller's flexion-positive torque tau and the perturbation.

Loads consistent with the reference (``StanceOptions.loads``). The reference motion is Winter's
A.3 stance stretched to 1.11 s; Winter's own hip loads belong to his 1.43 m/s gait, his subject
and a foot that carries an ankle moment, so on this plant they do not reproduce the reference
(driven by the measured knee moment the knee ends up degrees off). By default
(``"inverse_dynamics"``) the vertical hip force and the knee moment are Winter's, mass-scaled,
and the horizontal hip force F_x and the hip moment M_h are solved from the plant's own two
equations of motion along the reference motion (the shank's for F_x, the thigh's for M_h), so
the plant driven by the reference's knee moment moves exactly along theta_phys. ``"measured"``
keeps all of Winter's A.5 hip loads (the earlier plant, for comparison).

Integration: classical RK4 at a fixed 1 kHz step; the controller's torque is held over the
step (zero-order hold, as the real loop does); loads and perturbation are evaluated at the
RK4 stages (t, t + dt/2, t + dt).

Holding the leg up (`HipHold`). The plant is open-loop unstable: the leg falls about the ankle
(Re lambda ~ +10..13 1/s) whatever the knee does, and without knee stiffness the knee buckles
under the hip load (~ +35 1/s; eigenvalues of the linearised plant). Consistent loads do not
change that: they make the reference a solution, not a stable one. The user's own hip holds the
residual limb on its path, so by default the hip point is attached to the reference hip path
through a horizontal spring-damper (20 kN/m, 2 kN s/m, the user's hip/pelvis stiffness order of
magnitude); the vertical hip load stays purely feed-forward so the knee keeps its degree of
freedom. On the reference path the holding force is zero. The same choice is used for every row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..law.dynamics import ChainCoeffs, LegModel, chain_accel, stance_coeffs, stance_hip, winter_leg
from ..law.frames import SensorFrame
from ..units import DEG_PER_RAD
from .gait import StanceReference, stance_reference
from .perturbation import Perturbation


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class HipHold(_Frozen):
    """How the hip point is held on the measured hip path (a documented stabiliser).

    ``axes``: ``"x"`` (default: horizontal spring-damper; vertical load purely feed-forward),
    ``"xy"`` (both axes; removes the knee's freedom on a fixed ankle, for the consistency check
    only) or ``"none"`` (the paper's literal plant: the leg falls over).
    """

    axes: Literal["x", "xy", "none"] = Field(default="x", description="held axes of the hip point")
    k_n_m: float = Field(default=20_000.0, ge=0, le=1e6, description="hip spring stiffness, N/m")
    b_ns_m: float = Field(default=2_000.0, ge=0, le=1e5, description="hip damper, N s/m")


class StanceOptions(_Frozen):
    """Named modelling options the paper leaves open, with the defaults used for Table II."""

    height_m: float = Field(default=1.80, gt=1.0, le=2.3, description="body height, m")
    mass_kg: float = Field(default=85.0, gt=30, le=200, description="body mass, kg")
    duration_s: float = Field(default=1.11, gt=0.3, le=3.0, description="stance duration, s (2.7 km/h)")
    dt_s: float = Field(default=0.001, gt=0, le=0.005, description="fixed RK4 step, s")
    geometry: Literal["scaled", "winter_subject"] = Field(
        default="scaled", description="segments scaled to height/mass (paper), or Winter's own subject")
    hip_hold: HipHold = Field(default_factory=HipHold)
    ankle_moment: bool = Field(
        default=False, description="apply the measured ankle moment (the paper's passive pivot has none)")
    ankle_motion: bool = Field(default=False, description="move the ankle as measured (paper: fixed pivot)")
    reference: Literal["a3", "a4"] = Field(
        default="a3", description="reference knee angle: A.3 theta_t - theta_s (model-consistent) or A.4")
    loads: Literal["inverse_dynamics", "measured"] = Field(
        default="inverse_dynamics",
        description="hip F_x and M_h solved on this plant along the reference (consistent), or Winter's A.5")


@dataclass
class StanceResult:
    """Time series of one stance simulation (one row per 1 ms tick, n + 1 rows).

    Attributes: ``t_s``, ``knee_deg``, ``ref_deg`` (the chosen reference), ``ref_a3_deg``,
    ``ref_a4_deg``, ``tau_nm`` (commanded, flexion +), ``tau_pert_nm``, ``tau_total_nm``
    (tau + tau_pert), ``gait_state``, ``th_t_deg``, ``th_s_deg``, ``hold_force_n`` (hip holding
    force, N), ``tau_phys_nm`` (Winter's knee moment as a flexion-positive torque, mass-scaled).
    """

    t_s: np.ndarray
    knee_deg: np.ndarray
    ref_deg: np.ndarray
    ref_a3_deg: np.ndarray
    ref_a4_deg: np.ndarray
    tau_nm: np.ndarray
    tau_pert_nm: np.ndarray
    tau_total_nm: np.ndarray
    gait_state: np.ndarray
    th_t_deg: np.ndarray
    th_s_deg: np.ndarray
    hold_force_n: np.ndarray
    tau_phys_nm: np.ndarray

    def rmse_deg(self, window: Literal["full", "to_threshold"] = "full", threshold_deg: float = 20.0) -> float:
        """RMSE (eq. 19, typo fixed: sqrt(mean((theta_phys - theta_K)^2))), deg.

        ``window="full"``: every sample of the simulated stance, the paper's window;
        ``"to_threshold"`` (ours, a diagnostic): from heel strike until the reference knee angle
        first exceeds ``threshold_deg`` (the 2->3 transition angle of Table I).
        """
        e = self.ref_deg - self.knee_deg
        if window == "to_threshold":
            above = np.nonzero(self.ref_deg > threshold_deg)[0]
            e = e[: above[0]] if above.size else e
        return float(np.sqrt(np.mean(e * e)))


def stance_leg(opt: StanceOptions) -> LegModel:
    """Leg model of the simulation: scaled Winter segments, or Winter's subject."""
    if opt.geometry == "winter_subject":
        from ..law.dynamics import winter_subject_leg
        return winter_subject_leg()
    return winter_leg(opt.height_m, opt.mass_kg, phase="stance")


def inverse_dynamics_hip(k: ChainCoeffs, th_t: float, th_s: float, w_t: float, w_s: float, al_t: float,
                         al_s: float, F_y: float, M_k: float, M_a: float = 0.0, a_x: float = 0.0,
                         a_y: float = 0.0) -> tuple[float, float]:
    """Horizontal hip force F_x (N) and hip moment M_h (Nm) that give the chain the accelerations
    (al_t, al_s), rad/s^2, in the state (th_t, th_s, w_t, w_s), rad and rad/s, when the vertical
    hip force F_y (N), knee moment M_k (extensor +), ankle moment M_a (Nm) and pivot acceleration
    (a_x, a_y), m/s^2, are given: `chain_accel` solved for its loads (shank row for F_x, thigh
    row for M_h).
    """
    ct, st = math.cos(th_t), math.sin(th_t)
    cs, ss = math.cos(th_s), math.sin(th_s)
    fx, fy = -a_x, -k.g - a_y
    sD, M_ts = math.sin(th_t - th_s), k.c * math.cos(th_t - th_s)
    Q_t, Q_s = k.M_tt * al_t + M_ts * al_s, M_ts * al_t + k.M_ss * al_s
    F_x = (k.g_s * (-ss * fx + cs * fy) + k.L_s * cs * F_y + M_k + M_a + k.c * sD * w_t * w_t - Q_s) / (k.L_s * ss)
    M_h = Q_t - (k.g_t * (-st * fx + ct * fy) + k.L_t * (-st * F_x + ct * F_y) - M_k - k.c * sD * w_s * w_s)
    return F_x, M_h


class _Loads:
    """Feed-forward loads and the hip path sampled at the RK4 stage times (every dt/2)."""

    def __init__(self, ref: StanceReference, k: ChainCoeffs, opt: StanceOptions, n: int):
        h = opt.dt_s / 2
        ts = [i * h for i in range(2 * n + 1)]
        z = [0.0] * len(ts)
        self.F_y = [ref.F_y_fn(t) for t in ts]
        self.M_a = [ref.M_a_fn(t) for t in ts] if opt.ankle_moment else z
        self.a_x = [ref.a_x_fn(t) for t in ts] if opt.ankle_motion else z
        self.a_y = [ref.a_y_fn(t) for t in ts] if opt.ankle_motion else z
        self.M_k = [ref.M_k_fn(t) for t in ts]
        if opt.loads == "inverse_dynamics":
            # the exact derivatives of the angle splines, so that theta_phys solves the plant
            self.w_t_fn, self.w_s_fn = ref.dth_t_fn, ref.dth_s_fn
            ids = [inverse_dynamics_hip(k, ref.th_t_fn(t), ref.th_s_fn(t), ref.dth_t_fn(t), ref.dth_s_fn(t),
                                        ref.ddth_t_fn(t), ref.ddth_s_fn(t), self.F_y[j], self.M_k[j],
                                        self.M_a[j], self.a_x[j], self.a_y[j]) for j, t in enumerate(ts)]
            self.F_x, self.M_h = [x[0] for x in ids], [x[1] for x in ids]
        else:
            self.w_t_fn, self.w_s_fn = ref.w_t_fn, ref.w_s_fn
            self.F_x = [ref.F_x_fn(t) for t in ts]
            self.M_h = [ref.M_h_fn(t) for t in ts]
        self.hip = [stance_hip(k, ref.th_t_fn(t), ref.th_s_fn(t), self.w_t_fn(t), self.w_s_fn(t)) for t in ts]


@cache
def sound_leg(opt: StanceOptions) -> tuple[tuple[float, float, float, float], ...]:
    """The sound leg at every tick: (thigh deg, thigh deg/s, shank deg, shank deg/s), Winter convention.

    Winter's stride half a stride later (a symmetric gait, as the CLME is trained), on the same
    time stretch as the stance reference; for a CLME reference (``--clme paper``).
    """
    from .gait import stance_reference, stride_table

    st = stride_table()
    k = stance_reference(opt.duration_s, opt.mass_kg).time_scale
    n = round(opt.duration_s / opt.dt_s)
    phase = (np.arange(n + 1) * opt.dt_s / (k * st.stride_s) + 0.5) % 1.0
    c, d = st.columns, DEG_PER_RAD / (k * st.stride_s)
    cols = [np.interp(phase, st.phase, c["th_t"]) * DEG_PER_RAD, np.interp(phase, st.phase, c["dth_t"]) * d,
            np.interp(phase, st.phase, c["th_s"]) * DEG_PER_RAD, np.interp(phase, st.phase, c["dth_s"]) * d]
    return tuple(tuple(float(x) for x in row) for row in np.column_stack(cols))


@cache
def _loads(opt: StanceOptions) -> _Loads:
    """The loads of ``opt`` (read-only; cached: sampling the splines costs more than a stance)."""
    return _Loads(stance_reference(opt.duration_s, opt.mass_kg), stance_coeffs(stance_leg(opt)), opt,
                  round(opt.duration_s / opt.dt_s))


def simulate_stance(opt: StanceOptions, *, controller=None, perturbation: Perturbation | None = None,
                    knee_pd: tuple[float, float] | None = None) -> StanceResult:
    """Simulate one stance phase.

    Parameters
    ----------
    opt : StanceOptions
    controller : tuple (cfg, state, step), optional
        A compiled `controller.law` configuration, a fresh state and the ``step`` function;
        its flexion-positive torque is applied as M_k = -tau. Its frame carries the reference
        (theta_phys and its derivative) and the sound leg (`sound_leg`) for a CLME reference.
        Without it the knee is driven by the reference's knee moment (Winter's A.5, mass-scaled):
        the consistency check of the model.
    perturbation : Perturbation, optional
        Knee moment tau_pert(t), flexion +, added at the plant (not seen by the controller).
    knee_pd : (Nm/deg, Nms/deg), optional
        Only with the measured moment: a small PD about the reference knee angle on top of it,
        whose size shows how consistent model and data are.
    """
    ref = stance_reference(opt.duration_s, opt.mass_kg)
    k = stance_coeffs(stance_leg(opt))
    dt = opt.dt_s
    n = round(opt.duration_s / dt)
    L = _loads(opt)
    hold = opt.hip_hold
    kx = hold.k_n_m if hold.axes != "none" else 0.0
    bx = hold.b_ns_m if hold.axes != "none" else 0.0
    ky = hold.k_n_m if hold.axes == "xy" else 0.0
    by = hold.b_ns_m if hold.axes == "xy" else 0.0
    pert = perturbation.moment_nm if perturbation is not None else (lambda t: 0.0)
    ref_fn = ref.knee_a3_deg_fn if opt.reference == "a3" else ref.knee_a4_deg_fn
    M_k_ff = L.M_k if controller is None else [0.0] * len(L.M_k)

    def f(j, th_t, th_s, w_t, w_s, M_k_ctrl, t):
        hx, hy, hvx, hvy = stance_hip(k, th_t, th_s, w_t, w_s)
        px, py, pvx, pvy = L.hip[j]
        Fh_x = -kx * (hx - px) - bx * (hvx - pvx)
        Fh_y = -ky * (hy - py) - by * (hvy - pvy)
        M_k = M_k_ctrl + M_k_ff[j] - pert(t)
        a_t, a_s = chain_accel(k, th_t, th_s, w_t, w_s, L.F_x[j] + Fh_x, L.F_y[j] + Fh_y, L.M_h[j],
                               M_k, L.M_a[j], L.a_x[j], L.a_y[j])
        return w_t, w_s, a_t, a_s, Fh_x

    th_t, th_s = ref.th_t_fn(0.0), ref.th_s_fn(0.0)
    w_t, w_s = L.w_t_fn(0.0), L.w_s_fn(0.0)
    frame = SensorFrame()
    if controller is not None:
        cfg, cst, step = controller
        sound = sound_leg(opt)
    names = ("knee", "ref", "a3", "a4", "tau", "pert", "state", "tht", "ths", "hold", "phys")
    cols = {name: np.zeros(n + 1) for name in names}
    for i in range(n + 1):
        t = i * dt
        knee = (th_t - th_s) * DEG_PER_RAD
        dknee = (w_t - w_s) * DEG_PER_RAD
        r = ref_fn(t)
        if controller is not None:
            t_ns = i * round(dt * 1e9)
            frame.t_ns = frame.knee_t_ns = frame.imu_t_ns = t_ns
            frame.knee_angle_deg, frame.knee_velocity_deg_s = knee, dknee
            frame.thigh_angle_deg, frame.thigh_velocity_deg_s = th_t * DEG_PER_RAD, w_t * DEG_PER_RAD
            frame.reference_knee_angle_deg = r
            # the derivative of the reference angle itself: HuMRAC drives theta and dtheta errors
            # to zero together, so the two must agree (tabulated omega differs by a few deg/s)
            frame.reference_knee_velocity_deg_s = (ref_fn(t + 1e-4) - ref_fn(t - 1e-4)) / 2e-4
            frame.heel_strike = i == 0
            (frame.sound_thigh_angle_deg, frame.sound_thigh_velocity_deg_s, frame.sound_shank_angle_deg,
             frame.sound_shank_velocity_deg_s) = sound[i]
            cst, cmd = step(cst, frame, cfg)
            tau = cmd.knee_torque_nm
            M_k_ctrl = -tau
            state = cmd.gait_state
        else:
            M_k_ctrl = 0.0                      # the measured moment itself enters at the RK4 stages
            if knee_pd is not None:
                dref = (L.w_t_fn(t) - L.w_s_fn(t)) * DEG_PER_RAD
                M_k_ctrl = -(knee_pd[0] * (r - knee) + knee_pd[1] * (dref - dknee))
            tau = -(M_k_ctrl + L.M_k[min(2 * i, 2 * n)])
            state = 0
        _, _, _, _, hold_f = f(min(2 * i, 2 * n), th_t, th_s, w_t, w_s, M_k_ctrl, t)
        c = cols
        c["knee"][i], c["ref"][i], c["a3"][i], c["a4"][i] = knee, r, ref.knee_a3_deg_fn(t), ref.knee_a4_deg_fn(t)
        c["tau"][i], c["pert"][i], c["state"][i] = tau, pert(t), state
        c["tht"][i], c["ths"][i], c["hold"][i] = th_t * DEG_PER_RAD, th_s * DEG_PER_RAD, hold_f
        c["phys"][i] = -L.M_k[min(2 * i, 2 * n)]
        if i == n:
            break
        j = 2 * i
        h = 0.5 * dt
        k1 = f(j, th_t, th_s, w_t, w_s, M_k_ctrl, t)
        k2 = f(j + 1, th_t + h * k1[0], th_s + h * k1[1], w_t + h * k1[2], w_s + h * k1[3], M_k_ctrl, t + h)
        k3 = f(j + 1, th_t + h * k2[0], th_s + h * k2[1], w_t + h * k2[2], w_s + h * k2[3], M_k_ctrl, t + h)
        k4 = f(j + 2, th_t + dt * k3[0], th_s + dt * k3[1], w_t + dt * k3[2], w_s + dt * k3[3], M_k_ctrl, t + dt)
        th_t += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        th_s += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        w_t += dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        w_s += dt / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        if not (math.isfinite(th_t) and math.isfinite(th_s) and abs(w_t) < 1e4 and abs(w_s) < 1e4):
            for v in cols.values():
                v[i + 1:] = math.nan
            break
    c = cols
    return StanceResult(t_s=np.arange(n + 1) * dt, knee_deg=c["knee"], ref_deg=c["ref"], ref_a3_deg=c["a3"],
                        ref_a4_deg=c["a4"], tau_nm=c["tau"], tau_pert_nm=c["pert"],
                        tau_total_nm=c["tau"] + c["pert"],
                        gait_state=c["state"], th_t_deg=c["tht"], th_s_deg=c["ths"], hold_force_n=c["hold"],
                        tau_phys_nm=c["phys"])
