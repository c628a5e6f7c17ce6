"""How the virtual patient walks, from its own body state: the ``gait`` and ``humrac`` blocks of
``kneetune simulate --json``.

Everything here is computed after a walk from its 1 kHz channels (`controller.sim.patient.walk`
records them): the MuJoCo joint positions ``qpos`` (`controller.sim.patient.body` order), the
four foot touch sensors, the handrail force and HuMRAC's state. Definitions (docs/simulator.md,
"How the gait is measured"):

* A **stride** of a side runs from one heel strike of that side to the next, both while
  standing (no tick of a fall's pause between them), 0.4-4 s long; stance is heel strike to the
  first toe-off. The prosthetic side's events are the plant's own (the frame's ``heel_strike``
  and ``toe_off``); the sound side's come from its touch sensors by the same rule
  (`contact_events`).
* Angles are in degrees. Segment angles are **from vertical, forward positive** (a thigh ahead
  of the hip is flexed, a trunk leaning forward is positive); joint angles follow Schwartz
  (2008): hip flexion (thigh relative to trunk) positive, knee flexion positive, ankle
  dorsiflexion positive (0: foot at right angles to the shank).
* Normative curves: Schwartz 2008's **Slow** band (the band of the paper's 2.7 km/h for an
  adult), mean and +-1 SD every 2 % of the gait cycle, from ipsilateral heel strike.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

from . import body as B

#: Samples of a stride-normalised curve (0, 1, ..., 100 % of the stride).
CYCLE_POINTS = 101
#: Schwartz 2008 speed band the curves are compared with.
NORMATIVE_BAND = "Slow"
#: Schwartz 2008 quantity of each compared joint curve.
NORMATIVE_QUANTITY = {"hip": "Hip Flex/Extension", "knee": "Knee Flex/Extension",
                      "ankle": "Ankle Dorsi/Plantarflexion"}
#: A stride counts if it lasts this long, s (as the session analysis).
STRIDE_MIN_S, STRIDE_MAX_S = 0.4, 4.0
#: Foot load that counts as contact, body weights, and the debounce of an event, s (as the plant's).
CONTACT_BW = 0.02
DEBOUNCE_S = 0.1
#: The push-off window: toe-off +- this share of the stride.
PUSHOFF_WINDOW = 0.10
#: A handrail force at or above this share of its cap counts as at the cap.
AT_CAP = 0.99

_R2D = 180.0 / math.pi


@dataclass(frozen=True)
class Band:
    """A Schwartz 2008 joint curve on `CYCLE_POINTS` points of the stride, deg."""

    quantity: str
    mean_deg: np.ndarray
    minus_sd_deg: np.ndarray
    plus_sd_deg: np.ndarray


@cache
def normative(joint: str) -> Band:
    """Schwartz 2008's `NORMATIVE_BAND` curve of ``joint`` ("hip", "knee" or "ankle")."""
    quantity = NORMATIVE_QUANTITY[joint]
    text = resources.files("controller.sim").joinpath("data/schwartz2008_normative_gait_by_speed.csv").read_text()
    rows = sorted((float(r["pct_gait_cycle"]), float(r["mean_minus_1sd"]), float(r["mean"]), float(r["mean_plus_1sd"]))
                  for r in csv.DictReader(text.splitlines())
                  if (r["table"], r["quantity"], r["speed_group"]) == ("joint_rotations", quantity, NORMATIVE_BAND))
    a = np.array(rows)
    pct = np.linspace(0.0, 100.0, CYCLE_POINTS)
    return Band(quantity, *(np.interp(pct, a[:, 0], a[:, i]) for i in (2, 1, 3)))


# -- the body's geometry from its state -----------------------------------------------------
def _rot(phi: np.ndarray, px: float | np.ndarray, pz: float | np.ndarray) -> np.ndarray:
    """(px, pz) of a body turned by ``phi`` (about -y: counter-clockwise, x forward, z up), shape (n, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([px * c - pz * s, px * s + pz * c], axis=-1)


def joint_positions(qpos: np.ndarray, g: B.BodyGeometry) -> dict[str, np.ndarray]:
    """World (x, z) of the joints and foot spheres, m, for each row of ``qpos`` (shape (n, 10)).

    Keys: ``hip`` (the trunk's root), ``shoulder`` (top of the HAT), and for ``p`` and ``s``
    (prosthetic, sound) ``{side}_hip``, ``_knee``, ``_ankle``, ``_heel``, ``_toe``; each (n, 2).
    """
    q = np.atleast_2d(qpos)
    pitch = q[:, B.Q_PITCH]
    hip = np.stack([q[:, B.Q_X], g.hip_height_m + q[:, B.Q_Z]], axis=-1)
    out = {"hip": hip, "shoulder": hip + _rot(pitch, 0.0, g.L_hat)}
    zc = -(g.ankle_height_m - g.toe_radius_m)
    xh, xt = -g.heel_back_m, g.foot_length_m - g.heel_back_m
    for side, qh, qk, qa in (("p", B.Q_P_HIP, B.Q_P_KNEE, B.Q_P_ANKLE), ("s", B.Q_S_HIP, B.Q_S_KNEE, B.Q_S_ANKLE)):
        h = hip + _rot(pitch, 0.0, q[:, B.Q_HIKE]) if side == "p" else hip
        th_t = pitch + q[:, qh]
        th_s = th_t - q[:, qk]              # the knees turn about +y
        th_f = th_s + q[:, qa]
        knee = h + _rot(th_t, 0.0, -g.L_t)
        ankle = knee + _rot(th_s, 0.0, -g.L_s)
        out.update({f"{side}_hip": h, f"{side}_knee": knee, f"{side}_ankle": ankle,
                    f"{side}_heel": ankle + _rot(th_f, xh, zc), f"{side}_toe": ankle + _rot(th_f, xt, zc)})
    return out


def body_angles_deg(qpos: np.ndarray) -> dict[str, np.ndarray]:
    """The compared angles of each row of ``qpos``, deg (conventions: the module docstring).

    Keys: ``trunk`` (forward lean from vertical), ``p_thigh``, ``s_thigh`` (from vertical),
    ``p_hip``, ``s_hip`` (flexion, thigh relative to trunk), ``p_knee``, ``s_knee`` (flexion),
    ``s_ankle`` (dorsiflexion).
    """
    q = np.atleast_2d(qpos)
    pitch = q[:, B.Q_PITCH]
    return {"trunk": -pitch * _R2D,
            "p_thigh": (pitch + q[:, B.Q_P_HIP]) * _R2D, "s_thigh": (pitch + q[:, B.Q_S_HIP]) * _R2D,
            "p_hip": q[:, B.Q_P_HIP] * _R2D, "s_hip": q[:, B.Q_S_HIP] * _R2D,
            "p_knee": q[:, B.Q_P_KNEE] * _R2D, "s_knee": q[:, B.Q_S_KNEE] * _R2D,
            "s_ankle": q[:, B.Q_S_ANKLE] * _R2D}


# -- events and strides -------------------------------------------------------------------
def contact_events(load_n: np.ndarray, weight_n: float, dt_s: float = 0.001,
                   in_contact: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Heel strikes and toe-offs of one foot from its load after each tick (heel + toe sensors, N).

    The plant's rule and indexing: contact is a load above `CONTACT_BW` body weights; a heel
    strike needs `DEBOUNCE_S` since the last toe-off, a toe-off `DEBOUNCE_S` since the last heel
    strike (the first counts from tick 0; no heel strike before a toe-off); an event is reported
    at the tick after the step that made it (where the frame carries it). ``in_contact``: the
    foot counts as down before the first tick (default: as after it; the plant starts at a
    prosthetic heel strike, down).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Tick indices of heel strikes and of toe-offs.
    """
    on = np.asarray(load_n) > CONTACT_BW * weight_n
    n = len(on)
    if not n:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    contact = bool(on[0]) if in_contact is None else in_contact
    deb = round(DEBOUNCE_S / dt_s)
    bounds = [0, *(np.flatnonzero(on[1:] != on[:-1]) + 1).tolist(), n]
    hs, to = [], []
    t_hs, t_to = 0, None
    # the plant checks every tick: within a run of one load state, the event comes at the first
    # tick the debounce allows (frame index j reports the step of tick j - 1)
    for start, end in itertools.pairwise(bounds):
        down = bool(on[start])
        if down == contact or (down and t_to is None):
            continue
        j = max(start + 1, (t_to if down else t_hs) + deb)
        if j - 1 < end and j < n:
            (hs if down else to).append(j)
            contact = down
            if down:
                t_hs = j
            else:
                t_to = j
    return np.array(hs, np.int64), np.array(to, np.int64)


@dataclass(frozen=True)
class Stride:
    """One counted stride of one side: heel strike ``a``, toe-off ``off``, next heel strike ``b`` (ticks)."""

    a: int
    off: int
    b: int


def strides(hs: np.ndarray, to: np.ndarray, fallen: np.ndarray, dt_s: float = 0.001) -> list[Stride]:
    """The counted strides between consecutive heel strikes ``hs`` (see the module docstring)."""
    out = []
    for a, b in itertools.pairwise(hs.tolist()):
        if not STRIDE_MIN_S <= (b - a) * dt_s <= STRIDE_MAX_S or fallen[a:b + 1].any():
            continue
        k = np.searchsorted(to, a, side="right")
        if k < len(to) and to[k] < b:
            out.append(Stride(a, int(to[k]), b))
    return out


def cycle(y: np.ndarray, s: Stride) -> np.ndarray:
    """``y`` over the stride resampled to `CYCLE_POINTS` points (0-100 %)."""
    seg = y[s.a:s.b + 1]
    return np.interp(np.linspace(0, len(seg) - 1, CYCLE_POINTS), np.arange(len(seg)), seg)


def pearson(x: np.ndarray, y: np.ndarray) -> float | None:
    """Pearson's r of two curves; None if either is constant."""
    x, y = np.asarray(x, float) - np.mean(x), np.asarray(y, float) - np.mean(y)
    d = math.sqrt(float(x @ x) * float(y @ y))
    return float(x @ y) / d if d > 0 else None


def step_lengths_m(strike: np.ndarray, x_lead_m: np.ndarray, x_trail_m: np.ndarray) -> np.ndarray:
    """Step length at each heel strike of the leading foot: its ankle ahead of the other's, m."""
    return x_lead_m[strike] - x_trail_m[strike]


# -- the blocks ----------------------------------------------------------------------------
def _mean(x) -> float | None:
    return round(float(np.mean(x)), 3) if len(x) else None


def _r(v: float | None, nd: int = 3) -> float | None:
    return None if v is None else round(v, nd)


def gait_block(qpos: np.ndarray, touch_n: np.ndarray, fallen: np.ndarray, p_hs: np.ndarray, p_to: np.ndarray,
               g: B.BodyGeometry, handrail_n: np.ndarray, handrail_cap_n: float,
               dt_s: float = 0.001) -> dict:
    """The ``gait`` block of a walk.

    Parameters
    ----------
    qpos : numpy.ndarray, shape (n, 10)
        The body's joint positions each tick (m, rad).
    touch_n : numpy.ndarray, shape (n, 4)
        Touch sensors (prosthetic heel, toe, sound heel, toe), N.
    fallen : numpy.ndarray of bool, shape (n,)
        In a fall's pause.
    p_hs, p_to : numpy.ndarray of int
        The plant's prosthetic heel strikes and toe-offs (ticks).
    g : BodyGeometry
    handrail_n : numpy.ndarray, shape (n,)
        Handrail force on the trunk, N; ``handrail_cap_n`` its bound, N.

    Returns
    -------
    dict
        ``speed_m_s``, ``cadence_spm``, ``stride_s``, ``stance_s`` and ``step_length_m``
        (``prosthetic``, ``sound``), ``step_asymmetry``, ``trunk_pitch_range_deg``,
        ``residual_thigh_flexion_p99_deg``, ``sound_thigh_flexion_peak_deg``,
        ``sound_knee_swing_peak_deg``, ``sound_ankle_pushoff_plantarflexion_deg``,
        ``correlation`` (``sound_hip``, ``sound_knee``, ``sound_ankle``, ``residual_hip``) and
        ``handrail_at_cap_pct``; None where no stride counted.
    """
    up = ~fallen
    w = g.mass_kg * 9.81
    s_hs, s_to = contact_events(touch_n[:, B.S_S_HEEL] + touch_n[:, B.S_S_TOE], w, dt_s, in_contact=True)
    sp, ss = strides(p_hs, p_to, fallen, dt_s), strides(s_hs, s_to, fallen, dt_s)
    ang = body_angles_deg(qpos)
    pos = joint_positions(qpos, g)
    xp, xs, xh = pos["p_ankle"][:, 0], pos["s_ankle"][:, 0], pos["hip"][:, 0]
    Lp = step_lengths_m(np.array([s.a for s in sp], np.int64), xp, xs)
    Ls = step_lengths_m(np.array([s.a for s in ss], np.int64), xs, xp)
    lp, ls = _mean(Lp), _mean(Ls)
    asym = abs(lp - ls) / (0.5 * (lp + ls)) if lp is not None and ls is not None and lp + ls > 0 else None
    stride_s = _mean([(s.b - s.a) * dt_s for s in sp])
    tilt = ang["trunk"]
    t_pr = [float(np.ptp(tilt[s.a:s.b + 1])) for s in sp]
    pushoff = []
    for s in ss:
        h = round(PUSHOFF_WINDOW * (s.b - s.a))
        pushoff.append(-float(ang["s_ankle"][max(s.a, s.off - h):min(s.b, s.off + h) + 1].min()))

    def corr(key: str, joint: str, sts: list[Stride]) -> float | None:
        if not sts:
            return None
        return _r(pearson(np.mean([cycle(ang[key], s) for s in sts], axis=0), normative(joint).mean_deg))

    p_thigh = ang["p_thigh"][up]
    at_cap = (handrail_n[up] >= AT_CAP * handrail_cap_n) if handrail_cap_n > 0 else np.zeros(int(up.sum()), bool)
    return {
        "speed_m_s": _mean([(xh[s.b] - xh[s.a]) / ((s.b - s.a) * dt_s) for s in sp]),
        "cadence_spm": _r(120.0 / stride_s, 1) if stride_s else None,
        "stride_s": stride_s,
        "stance_s": {"prosthetic": _mean([(s.off - s.a) * dt_s for s in sp]),
                     "sound": _mean([(s.off - s.a) * dt_s for s in ss])},
        "step_length_m": {"prosthetic": lp, "sound": ls},
        "step_asymmetry": _r(asym),
        "trunk_pitch_range_deg": _r(_mean(t_pr), 2),
        "residual_thigh_flexion_p99_deg": _r(float(np.percentile(p_thigh, 99)), 2) if len(p_thigh) else None,
        "sound_thigh_flexion_peak_deg": _r(_mean([float(ang["s_thigh"][s.a:s.b + 1].max()) for s in ss]), 2),
        "sound_knee_swing_peak_deg": _r(_mean([float(ang["s_knee"][s.off:s.b + 1].max()) for s in ss]), 2),
        "sound_ankle_pushoff_plantarflexion_deg": _r(_mean(pushoff), 2),
        "correlation": {"sound_hip": corr("s_hip", "hip", ss), "sound_knee": corr("s_knee", "knee", ss),
                        "sound_ankle": corr("s_ankle", "ankle", ss), "residual_hip": corr("p_hip", "hip", sp)},
        "handrail_at_cap_pct": round(100.0 * float(np.mean(at_cap)), 2) if len(at_cap) else None,
    }


def humrac_block(reference_ok: np.ndarray, fallen: np.ndarray, p_hs: np.ndarray, p_to: np.ndarray,
                 on: np.ndarray, adaptive_limited: np.ndarray) -> dict:
    """The ``humrac`` block of a walk.

    Parameters
    ----------
    reference_ok : numpy.ndarray of bool, shape (n,)
        The six CLME inputs of the tick's frame inside the model's valid range
        (`controller.law.safety.clme_inputs_in_range`), whatever the mode.
    fallen : numpy.ndarray of bool
    p_hs, p_to : numpy.ndarray of int
        Prosthetic heel strikes and toe-offs (ticks): stance is from one to the next toe-off.
    on : numpy.ndarray, shape (n,)
        HuMRAC's on/off fade weight after the tick, 0-1.
    adaptive_limited : numpy.ndarray of bool
        The safety layer bounded tau_a this tick (``ADAPTIVE_LIMITED``).

    Returns
    -------
    dict
        ``reference_invalid_pct`` (of standing ticks), ``reference_invalid_stance_pct`` (of
        standing prosthetic-stance ticks), ``active_pct`` (standing ticks with HuMRAC fully on,
        weight 1), ``tau_a_at_bound_pct`` (of the ticks HuMRAC acts on, weight > 0; None if none).
    """
    up = ~fallen
    stance = np.zeros(len(up), bool)
    for a in p_hs.tolist():
        k = np.searchsorted(p_to, a, side="right")
        stance[a:int(p_to[k]) if k < len(p_to) else len(stance)] = True
    stance &= up
    acting = up & (on > 0.0)

    def pct(mask: np.ndarray, of: np.ndarray) -> float | None:
        return round(100.0 * float(np.mean(mask[of])), 2) if of.any() else None

    return {"reference_invalid_pct": pct(~reference_ok, up), "reference_invalid_stance_pct": pct(~reference_ok, stance),
            "active_pct": pct(on >= 1.0, up), "tau_a_at_bound_pct": pct(adaptive_limited, acting)}
