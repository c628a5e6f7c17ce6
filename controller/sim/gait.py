"""Gait reference data shipped with the package: Winter (2009) Appendix A, one stride.

Loads the packaged CSVs (see ``data/PROVENANCE.md``) into arrays in SI units and builds the
time-normalised, mass-scaled stance reference of the paper's simulation (Sec. III-A1):
stance from right heel contact (HCR, frame 28) to right toe-off (TOR, frame 70), stretched to
the simulated stance duration, forces and moments scaled by body mass.

Pitfalls avoided (each would corrupt the inverse dynamics): accelerations are Winter's tabulated
ones, never second derivatives of the 69.9 Hz angles; angular velocities are the tabulated
ones, divided by the time-stretch factor; tabulated accelerations by its square.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from ..law.dynamics import WINTER_SUBJECT_MASS_KG
from ..units import RAD_PER_DEG

#: Frames (1-based) of Winter's right heel contact and toe-off around the analysed stride.
HCR_FRAME = 28
TOR_FRAME = 70
HCR2_FRAME = 97


#: Winter (2009) Table A.3, segment kinematics (each table is one CSV in ``data/``)
WINTER_A3_FILE = "winter2009_A3_segment_kinematics.csv"


def read_table(name: str, data_dir: Path | None = None) -> dict[str, np.ndarray]:
    """One gait table (a CSV of ``data/``) as columns: floats, and ``event`` as strings.

    ``data_dir``: read ``name`` from that directory instead of the package's copy.
    """
    if data_dir is None:
        text = resources.files("controller.sim").joinpath(f"data/{name}").read_text()
    else:
        path = Path(data_dir) / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: pass --data DIR with the gait CSVs "
                                    "(the package ships them in controller/sim/data)")
        text = path.read_text(encoding="utf-8")
    rows = list(csv.DictReader(text.splitlines()))
    out = {}
    for k in rows[0]:
        if k == "event":
            out[k] = np.array([r[k] for r in rows])
        else:
            out[k] = np.array([float(r[k]) for r in rows])
    return out


def winter_a3(data_dir: Path | None = None) -> dict[str, np.ndarray]:
    """Winter (2009) Table A.3 (segment kinematics, 106 frames) as columns (`read_table`)."""
    return read_table(WINTER_A3_FILE, data_dir)


@cache
def winter_tables() -> dict[str, np.ndarray]:
    """Winter A.3, A.4 and A.5 merged into one dict of 106-frame columns (A.4 prefixed ``a4_``)."""
    a3 = winter_a3()
    a4, a5 = (read_table(f"winter2009_{n}.csv") for n in ("A4_joint_kinematics", "A5_reaction_forces_moments"))
    out = dict(a3)
    out.update({f"a4_{k}": v for k, v in a4.items() if k not in ("frame", "time_s", "event")})
    out.update({k: v for k, v in a5.items() if k not in ("frame", "time_s", "event")})
    return out


@dataclass(frozen=True)
class StanceReference:
    """Stance reference, time-normalised to ``duration_s`` and scaled to ``mass_kg``.

    Every attribute ending in ``_fn`` is a callable of stance time t in s (0 = heel strike),
    valid on [0, duration_s].

    Attributes
    ----------
    duration_s : float
        Simulated stance duration (paper: 1.11 s).
    time_scale : float
        duration_s / Winter's stance duration (0.601 s).
    load_scale : float
        mass_kg / 56.7 kg.
    th_t_fn, th_s_fn : callable
        Absolute thigh and shank angles, rad (A.3).
    w_t_fn, w_s_fn : callable
        Their angular velocities, rad/s (A.3 omega / time_scale).
    dth_t_fn, dth_s_fn, ddth_t_fn, ddth_s_fn : callable
        First (rad/s) and second (rad/s^2) derivatives of the angle splines ``th_t_fn``,
        ``th_s_fn``: the motion that is exactly the reference (for inverse dynamics).
    knee_a3_deg_fn, knee_a4_deg_fn : callable
        Reference knee flexion, deg: A.3 theta_t - theta_s (consistent with the model state)
        and A.4 (fibula-head line).
    F_x_fn, F_y_fn, M_h_fn : callable
        Hip force (N) and moment (Nm) of the upper body on the thigh (A.5), mass-scaled.
    M_k_fn, M_a_fn : callable
        Knee moment on the shank (extensor +) and ankle moment on the shank, Nm, mass-scaled.
    a_x_fn, a_y_fn : callable
        Ankle acceleration, m/s^2, from the tabulated shank COM and angular accelerations,
        divided by time_scale^2 (uses Winter's shank length ``ankle_com_m`` to the COM).
    """

    duration_s: float
    time_scale: float
    load_scale: float
    th_t_fn: object
    th_s_fn: object
    w_t_fn: object
    w_s_fn: object
    dth_t_fn: object
    dth_s_fn: object
    ddth_t_fn: object
    ddth_s_fn: object
    knee_a3_deg_fn: object
    knee_a4_deg_fn: object
    F_x_fn: object
    F_y_fn: object
    M_h_fn: object
    M_k_fn: object
    M_a_fn: object
    a_x_fn: object
    a_y_fn: object


#: Distance from the ankle to the shank COM of Winter's subject, m (0.568 x 0.422 m; see
#: `controller.law.dynamics.winter_subject_leg`).
_WINTER_ANKLE_TO_SHANK_COM_M = 0.422 * (1 - 0.432)
#: Distance from the hip to the thigh COM of Winter's subject, m (0.432 x 0.312 m).
_WINTER_HIP_TO_THIGH_COM_M = 0.432 * 0.312


@cache
def stance_reference(duration_s: float = 1.11, mass_kg: float = 85.0) -> StanceReference:
    """Build the stance reference (cubic splines through frames 25-73, a margin around stance).

    Parameters
    ----------
    duration_s : float
        Simulated stance duration, s (paper: 1.11 s at 2.7 km/h).
    mass_kg : float
        Body mass the loads are scaled to, kg.
    """
    w = winter_tables()
    sl = slice(HCR_FRAME - 1 - 3, TOR_FRAME + 3)          # 0-based frames 24..72
    t0 = w["time_s"][HCR_FRAME - 1]
    stance_winter_s = w["time_s"][TOR_FRAME - 1] - t0
    k = duration_s / stance_winter_s
    ls = mass_kg / WINTER_SUBJECT_MASS_KG
    t = (w["time_s"][sl] - t0) * k

    def sp(y, scale=1.0, nu=0):
        f = CubicSpline(t, np.asarray(y[sl], float) * scale)
        return lambda tt, f=f: float(f(tt, nu))

    th_t = w["thigh_theta_deg"] * RAD_PER_DEG
    th_s = w["leg_theta_deg"] * RAD_PER_DEG
    a_s, w_s = w["leg_alpha_rad_s2"], w["leg_omega_rad_s"]
    d = _WINTER_ANKLE_TO_SHANK_COM_M
    # ankle = shank COM - d e(theta_s): a_A = a_com - d (alpha e'(theta_s) - omega^2 e(theta_s))
    a_x = w["leg_com_ax_m_s2"] - d * (-a_s * np.sin(th_s) - w_s**2 * np.cos(th_s))
    a_y = w["leg_com_ay_m_s2"] - d * (a_s * np.cos(th_s) - w_s**2 * np.sin(th_s))
    return StanceReference(
        duration_s=duration_s, time_scale=k, load_scale=ls,
        th_t_fn=sp(th_t), th_s_fn=sp(th_s),
        w_t_fn=sp(w["thigh_omega_rad_s"], 1 / k), w_s_fn=sp(w_s, 1 / k),
        dth_t_fn=sp(th_t, nu=1), dth_s_fn=sp(th_s, nu=1), ddth_t_fn=sp(th_t, nu=2), ddth_s_fn=sp(th_s, nu=2),
        knee_a3_deg_fn=sp(w["thigh_theta_deg"] - w["leg_theta_deg"]),
        knee_a4_deg_fn=sp(w["a4_knee_angle_deg"]),
        F_x_fn=sp(w["thigh_hip_rx_N"], ls), F_y_fn=sp(w["thigh_hip_ry_N"], ls),
        M_h_fn=sp(w["thigh_hip_moment_Nm"], ls),
        M_k_fn=sp(w["leg_knee_moment_Nm"], ls), M_a_fn=sp(w["leg_ankle_moment_Nm"], ls),
        a_x_fn=sp(a_x, 1 / k**2), a_y_fn=sp(a_y, 1 / k**2),
    )


@dataclass(frozen=True)
class StrideTable:
    """One stride (HCR to HCR, Winter frames 28-97) sampled on a uniform phase grid.

    ``phase`` runs over [0, 1] in ``n`` + 1 points (0 = heel strike); angles in rad, angular
    velocities and accelerations per unit of phase (multiply by 1/T_stride and 1/T_stride^2),
    forces and moments per kg of body mass. ``stance_fraction`` is Winter's toe-off phase
    (0.61), ``stride_s`` the stride's duration (0.987 s).
    """

    phase: np.ndarray
    stance_fraction: float
    columns: dict[str, np.ndarray]
    stride_s: float


@cache
def stride_table(n: int = 1000) -> StrideTable:
    """Winter's stride as periodic cubic splines on a uniform phase grid of ``n`` intervals."""
    w = winter_tables()
    i0, i1 = HCR_FRAME - 1, HCR2_FRAME - 1
    t = w["time_s"][i0:i1 + 1]
    T = t[-1] - t[0]
    ph = (t - t[0]) / T
    grid = np.linspace(0.0, 1.0, n + 1)

    def per(y, nu=0):
        y = np.asarray(y[i0:i1 + 1], float).copy()
        y[-1] = y[0]                           # close the stride (Winter's two HCR differ a little)
        return CubicSpline(ph, y, bc_type="periodic")(grid, nu)

    th_t = np.unwrap(w["thigh_theta_deg"] * RAD_PER_DEG)
    # hip = thigh COM + c e(theta_t), c = COM-to-hip distance of Winter's subject
    c, a_t, w_t = _WINTER_HIP_TO_THIGH_COM_M, w["thigh_alpha_rad_s2"], w["thigh_omega_rad_s"]
    hip_ax = w["thigh_com_ax_m_s2"] + c * (-a_t * np.sin(th_t) - w_t**2 * np.cos(th_t))
    hip_ay = w["thigh_com_ay_m_s2"] + c * (a_t * np.cos(th_t) - w_t**2 * np.sin(th_t))
    th_s = np.unwrap(w["leg_theta_deg"] * RAD_PER_DEG)
    cols = {
        "th_t": per(th_t), "th_s": per(th_s),
        # derivatives of the angle splines: the reference velocity consistent with the reference angle
        "dth_t": per(th_t, 1), "dth_s": per(th_s, 1),
        "w_t": per(w["thigh_omega_rad_s"] * T), "w_s": per(w["leg_omega_rad_s"] * T),
        "alpha_t": per(w["thigh_alpha_rad_s2"] * T * T),
        "F_x": per(w["thigh_hip_rx_N"] / WINTER_SUBJECT_MASS_KG),
        "F_y": per(w["thigh_hip_ry_N"] / WINTER_SUBJECT_MASS_KG),
        "M_h": per(w["thigh_hip_moment_Nm"] / WINTER_SUBJECT_MASS_KG),
        "M_a": per(w["leg_ankle_moment_Nm"] / WINTER_SUBJECT_MASS_KG),
        "hip_ax": per(hip_ax * T * T), "hip_ay": per(hip_ay * T * T),
    }
    stance = (w["time_s"][TOR_FRAME - 1] - t[0]) / T
    return StrideTable(phase=grid, stance_fraction=float(stance), columns=cols, stride_s=float(T))

