"""Planar leg models of Fig. 2 and Winter's anthropometrics.

Used by the simulator (`controller.sim`) and, later, by HuMRAC's reference models, so the
equations are plain scalar functions of floats (no numpy, no allocation): the same source runs
as Python and, wrapped in ``numba.njit``, as a compiled kernel.

Conventions (Winter 2009, Appendix A; `controller.law.frames`)
----------------------------------------------------------
Angles are absolute, counter-clockwise from the +x (walking) direction, of the line from a
segment's distal to its proximal end, so a vertical segment is pi/2 rad (90 deg). The state is
x = (theta_t, theta_s, omega_t, omega_s) in rad and rad/s; knee flexion is theta_K = theta_t -
theta_s. With e(theta) = (cos theta, sin theta) and e'(theta) = (-sin theta, cos theta):

* ``M_k``: moment of the thigh on the shank at the knee, CCW positive (Winter A.5
  ``leg_knee_moment_Nm``): **extensor positive**. A flexion-positive controller torque tau acts
  as M_k = -tau.
* ``M_h``: moment of the upper body on the thigh (A.5 ``thigh_hip_moment_Nm``), CCW positive.
* ``F_x, F_y``: force of the upper body on the thigh at the hip (A.5 ``thigh_hip_r*_N``).
* ``M_a``: moment on the shank at the ankle (A.5 ``leg_ankle_moment_Nm``).
* ``a_x, a_y``: acceleration of the model's pivot (ankle in stance, hip in swing), m/s^2; the
  equations are written in the pivot's frame, so it enters as the d'Alembert field
  f = (-a_x, -g - a_y) on every mass.

Derivation (Lagrange, once, by hand; checked by `tests/controller/law/test_dynamics.py` against energy
conservation and a finite-difference Lagrangian)
---------------------------------------------------------------------------------------
Both models are two rigid segments in a chain, so both have the form

    [M_tt        c cos D] [alpha_t]   [ -c sin D omega_s^2 + Q_t ]
    [c cos D     M_ss   ] [alpha_s] = [ +c sin D omega_t^2 + Q_s ],      D = theta_t - theta_s,

solved in closed form (Cramer's rule, det = M_tt M_ss - c^2 cos^2 D > 0).

(b)/(c) Stance, double inverted pendulum on an ankle pivot. Shank COM at d_s (from the ankle)
along e(theta_s), knee at L_s e(theta_s), thigh COM at d_t (from the knee) along e(theta_t),
hip at L_s e(theta_s) + L_t e(theta_t), optional HAT point mass m_h at the hip (model b; 0 for
model c)::

    M_tt = m_t d_t^2 + I_t + m_h L_t^2
    M_ss = m_s d_s^2 + I_s + (m_t + m_h) L_s^2
    c    = (m_t d_t + m_h L_t) L_s
    Q_t  = (m_t d_t + m_h L_t) (f . e'(theta_t)) + L_t (F . e'(theta_t)) + M_h - M_k
    Q_s  = (m_s d_s + (m_t + m_h) L_s) (f . e'(theta_s)) + L_s (F . e'(theta_s)) + M_k + M_a

(a) Swing, double pendulum hanging from the hip. Knee at -L_t e(theta_t) from the hip, thigh
COM at c_t (from the hip) along -e(theta_t), shank(+foot) COM at c_s (from the knee) along
-e(theta_s)::

    M_tt = m_t c_t^2 + I_t + m_s L_t^2
    M_ss = m_s c_s^2 + I_s
    c    = m_s L_t c_s
    Q_t  = -(m_t c_t + m_s L_t) (f . e'(theta_t)) + M_h - M_k
    Q_s  = -m_s c_s (f . e'(theta_s)) + M_k

I are the segments' moments of inertia about their COM, I = m (rho L)^2 (Winter Table 4.1).
"""

from __future__ import annotations

import csv
import math
from functools import cache
from importlib import resources
from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from ..units import G_M_S2


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------------------------------------
# Anthropometrics
# ---------------------------------------------------------------------------------------------

class Segment(_Frozen):
    """One rigid segment.

    Attributes
    ----------
    mass_kg : float
    length_m : float
        Proximal to distal joint centre.
    com_from_proximal_m : float
        Distance of the centre of mass from the proximal joint (hip for the thigh, knee for
        the shank).
    inertia_com_kgm2 : float
        Moment of inertia about the centre of mass, sagittal axis.
    """

    mass_kg: float = Field(gt=0, le=100, description="segment mass, kg")
    length_m: float = Field(gt=0.05, le=1.5, description="joint-to-joint length, m")
    com_from_proximal_m: float = Field(ge=0, le=2, description="COM distance from the proximal joint, m")
    inertia_com_kgm2: float = Field(gt=0, le=10, description="inertia about the COM, kg m^2")

    @property
    def com_from_distal_m(self) -> float:
        """COM distance from the distal joint, m."""
        return self.length_m - self.com_from_proximal_m


class ProsthesisParams(_Frozen):
    """Shank (+ foot) of the prosthetic side.

    The ANGELAA CAD values the paper used are not public. ``None`` fields fall back to Winter's
    physiological segment of the same body, so the default prosthesis is the sound leg's shank
    (stance: Winter "leg_shank", the foot lies on the ground; swing: Winter "foot_and_leg").
    """

    mass_kg: float | None = Field(default=None, gt=0, le=20, description="shank+foot mass, kg (None: Winter)")
    com_from_knee_m: float | None = Field(
        default=None, gt=0, le=1, description="COM distance from the knee, m (None: Winter)")
    inertia_com_kgm2: float | None = Field(
        default=None, gt=0, le=2, description="inertia about the COM, kg m^2 (None: Winter)")


class LegModel(_Frozen):
    """Parameters of one leg model of Fig. 2.

    Attributes
    ----------
    thigh, shank : Segment
        Residual limb (thigh) and prosthetic shank.
    hat_mass_kg : float
        Head-arms-trunk point mass at the hip (Fig. 2b); 0 for Fig. 2c.
    g_m_s2 : float
        Gravity.
    """

    thigh: Segment
    shank: Segment
    hat_mass_kg: float = Field(default=0.0, ge=0, le=300, description="HAT point mass at the hip, kg")
    g_m_s2: float = Field(default=G_M_S2, gt=0, le=20, description="gravity, m/s^2")


class Anthropometry(NamedTuple):
    """One row of Winter Table 4.1 + Fig. 4.1 (fractions)."""

    mass_fraction: float
    com_fraction_from_proximal: float
    rog_com_fraction: float | None
    length_fraction_of_height: float | None

    def length_fraction(self) -> float:
        """`length_fraction_of_height`; ValueError for a segment whose length the table leaves out."""
        if self.length_fraction_of_height is None:
            raise ValueError("Winter's table gives no length for this segment")
        return self.length_fraction_of_height


@cache
def winter_table() -> dict[str, Anthropometry]:
    """Winter (2009) Table 4.1 with Fig. 4.1 lengths, from the packaged CSV (see PROVENANCE.md)."""
    text = resources.files("controller.sim").joinpath("data/winter2009_anthropometrics.csv").read_text()
    out = {}
    for row in csv.DictReader(text.splitlines()):
        def num(k: str, row: dict[str, str] = row) -> float | None:
            return float(row[k]) if row[k] else None
        mass, com = num("mass_fraction_of_body_mass"), num("com_fraction_from_proximal")
        if mass is None or com is None:
            raise ValueError(f"winter2009_anthropometrics.csv: {row['segment']} lacks its mass or COM fraction")
        out[row["segment"]] = Anthropometry(mass, com, num("rog_about_com_fraction_of_length"),
                                            num("length_fraction_of_height"))
    return out


def winter_segment(name: str, height_m: float, mass_kg: float, length_m: float | None = None) -> Segment:
    """Segment ``name`` of Winter Table 4.1 scaled to a body.

    Parameters
    ----------
    name : str
        Row of the table, e.g. ``"thigh"``, ``"leg_shank"``, ``"foot_and_leg"``.
    height_m, mass_kg : float
        Body height and mass.
    length_m : float, optional
        Segment length; default ``length_fraction_of_height * height_m`` (Fig. 4.1).
    """
    a = winter_table()[name]
    if a.rog_com_fraction is None:
        raise ValueError(f"Winter's table gives no radius of gyration for {name!r}")
    L = length_m if length_m is not None else a.length_fraction() * height_m
    m = a.mass_fraction * mass_kg
    return Segment(mass_kg=m, length_m=L, com_from_proximal_m=a.com_fraction_from_proximal * L,
                   inertia_com_kgm2=m * (a.rog_com_fraction * L) ** 2)


def winter_leg(height_m: float = 1.80, mass_kg: float = 85.0, *, phase: str = "stance",
               prosthesis: ProsthesisParams | None = None, with_hat: bool = False) -> LegModel:
    """Leg model scaled from Winter's table (paper: 1.80 m, 85 kg).

    Parameters
    ----------
    height_m, mass_kg : float
        Body height and mass.
    phase : {"stance", "swing"}
        Stance uses Winter's shank alone (the foot rests on the ground, the ankle is the
        pivot); swing uses shank + foot as one segment.
    prosthesis : ProsthesisParams, optional
        Overrides of the prosthetic shank; default: Winter's physiological values.
    with_hat : bool
        Add the HAT (0.678 M, Winter) as a point mass at the hip (Fig. 2b).
    """
    if phase not in ("stance", "swing"):
        raise ValueError(f"phase must be 'stance' or 'swing', not {phase!r}")
    thigh = winter_segment("thigh", height_m, mass_kg)
    shank = winter_segment("leg_shank" if phase == "stance" else "foot_and_leg", height_m, mass_kg,
                           length_m=winter_table()["leg_shank"].length_fraction() * height_m)
    p = prosthesis or ProsthesisParams()
    shank = Segment(mass_kg=p.mass_kg or shank.mass_kg, length_m=shank.length_m,
                    com_from_proximal_m=p.com_from_knee_m or shank.com_from_proximal_m,
                    inertia_com_kgm2=p.inertia_com_kgm2 or shank.inertia_com_kgm2)
    hat = winter_table()["HAT"].mass_fraction * mass_kg if with_hat else 0.0
    return LegModel(thigh=thigh, shank=shank, hat_mass_kg=hat)


#: Winter's Appendix A subject (56.7 kg). Its geometry is not tabulated; these values come from
#: a regression of the A.5 segment moment balance (least squares over the stride):
#: thigh 0.312 m, shank 0.422 m, COM at 0.432 L from proximal, I_t 0.053, I_s 0.034 kg m^2.
#: Masses are Winter's fractions of 56.7 kg. Use this for consistency checks against A.5 only.
WINTER_SUBJECT_MASS_KG = 56.7


def winter_subject_leg() -> LegModel:
    """Leg of Winter's Appendix A subject (for the knee-moment consistency check)."""
    m = WINTER_SUBJECT_MASS_KG
    return LegModel(
        thigh=Segment(mass_kg=0.100 * m, length_m=0.312, com_from_proximal_m=0.432 * 0.312, inertia_com_kgm2=0.053),
        shank=Segment(mass_kg=0.0465 * m, length_m=0.422, com_from_proximal_m=0.432 * 0.422, inertia_com_kgm2=0.034),
    )


# ---------------------------------------------------------------------------------------------
# Equations of motion (scalar, numba-compilable)
# ---------------------------------------------------------------------------------------------

class ChainCoeffs(NamedTuple):
    """Constant coefficients of a two-segment chain (see the module docstring).

    ``M_tt, M_ss, c`` as in the mass matrix; ``g_t, g_s`` multiply (f . e'(theta)) in Q_t, Q_s
    (negative for the hanging swing chain); ``L_t, L_s`` are the arms of the hip force (0 for
    swing, where the hip is the pivot); ``g`` is gravity.
    """

    M_tt: float
    M_ss: float
    c: float
    g_t: float
    g_s: float
    L_t: float
    L_s: float
    g: float


def stance_coeffs(leg: LegModel) -> ChainCoeffs:
    """Coefficients of the stance double inverted pendulum (Fig. 2b with HAT, 2c without)."""
    t, s, m_h = leg.thigh, leg.shank, leg.hat_mass_kg
    d_t, d_s = t.com_from_distal_m, s.com_from_distal_m
    L_t, L_s = t.length_m, s.length_m
    return ChainCoeffs(
        M_tt=t.mass_kg * d_t**2 + t.inertia_com_kgm2 + m_h * L_t**2,
        M_ss=s.mass_kg * d_s**2 + s.inertia_com_kgm2 + (t.mass_kg + m_h) * L_s**2,
        c=(t.mass_kg * d_t + m_h * L_t) * L_s,
        g_t=t.mass_kg * d_t + m_h * L_t,
        g_s=s.mass_kg * d_s + (t.mass_kg + m_h) * L_s,
        L_t=L_t, L_s=L_s, g=leg.g_m_s2,
    )


def swing_coeffs(leg: LegModel) -> ChainCoeffs:
    """Coefficients of the swing double pendulum about the hip (Fig. 2a)."""
    t, s = leg.thigh, leg.shank
    c_t, c_s, L_t = t.com_from_proximal_m, s.com_from_proximal_m, t.length_m
    return ChainCoeffs(
        M_tt=t.mass_kg * c_t**2 + t.inertia_com_kgm2 + s.mass_kg * L_t**2,
        M_ss=s.mass_kg * c_s**2 + s.inertia_com_kgm2,
        c=s.mass_kg * L_t * c_s,
        g_t=-(t.mass_kg * c_t + s.mass_kg * L_t),
        g_s=-s.mass_kg * c_s,
        L_t=0.0, L_s=0.0, g=leg.g_m_s2,
    )


def chain_accel(k: ChainCoeffs, th_t: float, th_s: float, w_t: float, w_s: float,
                F_x: float, F_y: float, M_h: float, M_k: float, M_a: float,
                a_x: float, a_y: float) -> tuple[float, float]:
    """Angular accelerations (alpha_t, alpha_s), rad/s^2, of a chain (module docstring).

    Parameters
    ----------
    k : ChainCoeffs
        From :func:`stance_coeffs` or :func:`swing_coeffs`.
    th_t, th_s : float
        Absolute thigh and shank angles, rad.
    w_t, w_s : float
        Their angular velocities, rad/s.
    F_x, F_y : float
        Hip force on the thigh, N (ignored in swing: the hip is the pivot).
    M_h, M_k, M_a : float
        Hip moment on the thigh, knee moment on the shank (extensor +), ankle moment on the
        shank, Nm.
    a_x, a_y : float
        Acceleration of the pivot, m/s^2.
    """
    ct, st = math.cos(th_t), math.sin(th_t)
    cs, ss = math.cos(th_s), math.sin(th_s)
    fx, fy = -a_x, -k.g - a_y
    D = th_t - th_s
    cD, sD = math.cos(D), math.sin(D)
    Q_t = k.g_t * (-st * fx + ct * fy) + k.L_t * (-st * F_x + ct * F_y) + M_h - M_k - k.c * sD * w_s * w_s
    Q_s = k.g_s * (-ss * fx + cs * fy) + k.L_s * (-ss * F_x + cs * F_y) + M_k + M_a + k.c * sD * w_t * w_t
    M_ts = k.c * cD
    det = k.M_tt * k.M_ss - M_ts * M_ts
    return (k.M_ss * Q_t - M_ts * Q_s) / det, (k.M_tt * Q_s - M_ts * Q_t) / det


def chain_energy_j(k: ChainCoeffs, th_t: float, th_s: float, w_t: float, w_s: float) -> float:
    """Kinetic + potential energy of a chain on a fixed pivot, J (zero potential at the pivot)."""
    T = 0.5 * (k.M_tt * w_t * w_t + k.M_ss * w_s * w_s) + k.c * math.cos(th_t - th_s) * w_t * w_s
    V = k.g * (k.g_t * math.sin(th_t) + k.g_s * math.sin(th_s))
    return T + V


def stance_hip(k: ChainCoeffs, th_t: float, th_s: float, w_t: float, w_s: float) -> tuple[float, float, float, float]:
    """Hip position (x, y), m, and velocity (vx, vy), m/s, relative to the ankle pivot (stance)."""
    ct, st = math.cos(th_t), math.sin(th_t)
    cs, ss = math.cos(th_s), math.sin(th_s)
    return (k.L_s * cs + k.L_t * ct, k.L_s * ss + k.L_t * st,
            -k.L_s * ss * w_s - k.L_t * st * w_t, k.L_s * cs * w_s + k.L_t * ct * w_t)


def shank_accel_prescribed_thigh(k: ChainCoeffs, th_t: float, th_s: float, w_t: float, alpha_t: float,
                                 M_k: float, a_x: float, a_y: float) -> float:
    """Shank acceleration, rad/s^2, of the swing chain when the thigh motion is prescribed.

    The second row of the swing equations with alpha_t known (the residual limb is driven by
    the user's hip; only the prosthetic shank is free).
    """
    cs, ss = math.cos(th_s), math.sin(th_s)
    fx, fy = -a_x, -k.g - a_y
    D = th_t - th_s
    Q_s = k.g_s * (-ss * fx + cs * fy) + M_k + k.c * math.sin(D) * w_t * w_t
    return (Q_s - k.c * math.cos(D) * alpha_t) / k.M_ss
