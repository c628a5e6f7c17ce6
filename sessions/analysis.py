"""Stride analysis of recorded trials: stance RMSE (eq. 19, Table IV) and gait-cycle curves (Fig. 6).

Strides run from one prosthetic-side heel strike to the next (the recorded ``gait_events``,
bit 0 heel strike, bit 1 toe off); stance is heel strike to the first toe off after it. Per
stride, the stance-phase RMSE between the knee angle theta_K and the physiological reference
theta_phys is (eq. 19 with its typo fixed)::

    RMSE = sqrt(mean((theta_phys - theta_K)^2))

Two named switches where the paper leaves room:

* ``reference``: ``"recorded"`` uses the reference channel the controller ran with
  (theta_phys from the simulator's data, or the CLME estimate on the hardware); ``"normative"``
  uses the Schwartz 2008 mean at the session's speed band, laid onto each stride's 0-100 %
  (the paper's "mean physiological knee joint trajectory synchronized with the gait cycle").
  Default ``"recorded"``; the report states which.
* ``rate_hz``: the paper downsampled to 250 Hz before the analysis (Sec. IV-B); so does the
  default. Events are located at the full 1 kHz first.

A stride counts if it lasts ``min_stride_s``-``max_stride_s``, has a toe off and a finite
reference; the others are counted by reason. Delta % of a condition is
100 (RMSE_2 - RMSE_1) / RMSE_1 (Table IV: negative when mode 2 deviates less).
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any, Literal

import numpy as np

from controller.runtime.ipc import Flag, GaitEvent

#: Samples of a stride-normalised curve (0, 1, ..., 100 % of the gait cycle).
CYCLE_POINTS = 101
BANDS = ("VerySlow", "Slow", "Free", "Fast", "VeryFast")
#: Why a stride is left out when its reference (or knee angle) is not finite.
REJECT_REFERENCE = "reference or angle not finite"


@dataclass(frozen=True)
class AnalysisOptions:
    """Choices of the stride analysis (see the module docstring)."""

    reference: Literal["recorded", "normative"] = "recorded"
    rate_hz: float = 250.0
    min_stride_s: float = 0.4
    max_stride_s: float = 4.0

    def __post_init__(self) -> None:
        if self.reference not in ("recorded", "normative"):
            raise ValueError("reference must be 'recorded' or 'normative'")
        if not 10 <= self.rate_hz <= 1000:
            raise ValueError("rate_hz must be 10-1000")
        if not 0 < self.min_stride_s < self.max_stride_s:
            raise ValueError("need 0 < min_stride_s < max_stride_s")


@dataclass(frozen=True)
class NormativeBand:
    """Schwartz 2008 knee flexion at one speed band, on `CYCLE_POINTS` points, deg."""

    band: str
    v_star: float
    foot_off_pct: float
    mean_deg: np.ndarray
    minus_sd_deg: np.ndarray
    plus_sd_deg: np.ndarray


@dataclass(frozen=True)
class TrialAnalysis:
    """Strides of one trial.

    Attributes
    ----------
    rmse_deg : numpy.ndarray, shape (n_strides,)
        Stance RMSE per counted stride, deg.
    stride_s : numpy.ndarray, shape (n_strides,)
    stance_pct : numpy.ndarray, shape (n_strides,)
        Toe off, % of the gait cycle.
    knee_cycles_deg, torque_cycles_nm, reference_cycles_deg : numpy.ndarray, shape (n_strides, 101)
    rejected : dict
        Strides left out, by reason.
    """

    rmse_deg: np.ndarray
    stride_s: np.ndarray
    stance_pct: np.ndarray
    knee_cycles_deg: np.ndarray
    torque_cycles_nm: np.ndarray
    reference_cycles_deg: np.ndarray
    rejected: dict[str, int] = field(default_factory=dict)
    heel_strikes: int = 0
    samples: int = 0

    @property
    def n_strides(self) -> int:
        return len(self.rmse_deg)

    def summary(self) -> dict[str, Any]:
        """RMSE mean and SD (deg), stride count, mean stride time and stance share."""
        r = self.rmse_deg
        return {"n_strides": self.n_strides,
                "rmse_mean_deg": float(r.mean()) if len(r) else None,
                "rmse_sd_deg": float(r.std(ddof=1)) if len(r) > 1 else None,
                "stride_mean_s": float(self.stride_s.mean()) if len(r) else None,
                "stance_mean_pct": float(self.stance_pct.mean()) if len(r) else None,
                "rejected": dict(self.rejected), "heel_strikes": self.heel_strikes, "samples": self.samples}


@cache
def _normative_rows() -> dict[str, np.ndarray]:
    text = resources.files("sessions").joinpath("data/schwartz2008_knee_flexion.csv").read_text()
    out: dict[str, list[tuple[float, float, float, float]]] = {}
    for r in csv.DictReader(text.splitlines()):
        out.setdefault(r["speed_group"], []).append(
            (float(r["pct_gait_cycle"]), float(r["mean_minus_1sd"]), float(r["mean"]), float(r["mean_plus_1sd"])))
    return {k: np.array(sorted(v)) for k, v in out.items()}


@cache
def _band_speeds() -> dict[str, tuple[float, float]]:
    text = resources.files("controller.sim").joinpath("data/schwartz2008_speed_groups_and_events.csv").read_text()
    rows = list(csv.DictReader(text.splitlines()))

    def val(kind: str, prefix: str, band: str) -> float:
        return next(float(r["mean"]) for r in rows
                    if r["kind"] == kind and r["parameter"].startswith(prefix) and r["speed_group"] == band)
    return {b: (val("anova_descriptive", "Dimensionless Speed", b), 100 * val("cycle_event", "Ipsilateral Foot Off", b))
            for b in BANDS}


def normative_band(speed_m_s: float, height_m: float) -> NormativeBand:
    """The Schwartz band nearest in dimensionless speed v* = v / sqrt(g 0.530 H).

    Parameters
    ----------
    speed_m_s : float
        Walking speed, m/s.
    height_m : float
        Body height, m.
    """
    v_star = speed_m_s / math.sqrt(9.81 * 0.530 * height_m)
    speeds = _band_speeds()
    band = min(BANDS, key=lambda b: abs(speeds[b][0] - v_star))
    rows = _normative_rows()[band]
    pct = np.linspace(0, 100, CYCLE_POINTS)
    return NormativeBand(band, v_star, speeds[band][1], np.interp(pct, rows[:, 0], rows[:, 2]),
                         np.interp(pct, rows[:, 0], rows[:, 1]), np.interp(pct, rows[:, 0], rows[:, 3]))


def _cycle(y: np.ndarray, a: int | np.integer, b: int | np.integer) -> np.ndarray:
    seg = y[a:b + 1]
    return np.interp(np.linspace(0, len(seg) - 1, CYCLE_POINTS), np.arange(len(seg)), seg)


def analyse_trial(records: np.ndarray, options: AnalysisOptions | None = None,
                  normative: NormativeBand | None = None) -> TrialAnalysis:
    """Strides, stance RMSE and gait-cycle curves of one trial's records.

    Parameters
    ----------
    records : numpy.ndarray
        Recorded records (fields of `controller.runtime.ipc.FIELDS`), 1 kHz, oldest first.
    options : AnalysisOptions
    normative : NormativeBand or None
        Needed for ``reference="normative"``.
    """
    opt = options or AnalysisOptions()
    if opt.reference == "normative" and normative is None:
        raise ValueError("reference='normative' needs the normative band")
    n = len(records)
    dt_s = 1e-3
    if n > 1:
        d = np.diff(records["t_ns"][: min(n, 2000)])
        if len(d) and np.median(d) > 0:
            dt_s = float(np.median(d)) * 1e-9
    ev = records["gait_events"] if n else np.empty(0, np.int64)
    hs = np.flatnonzero(ev & GaitEvent.HEEL_STRIKE)
    to = np.flatnonzero(ev & GaitEvent.TOE_OFF)
    knee = records["knee_angle_deg"] if n else np.empty(0)
    ref = records["reference_knee_angle_deg"] if n else np.empty(0)
    tau = records["knee_torque_nm"] if n else np.empty(0)
    # a simulated patient's fall (a recording from before the field has none)
    fallen = records["fallen"] if n and "fallen" in (records.dtype.names or ()) else None
    step = max(1, round(1.0 / (opt.rate_hz * dt_s)))
    rejected: dict[str, int] = {}
    rmse, stride_s, stance_pct, kc, tc, rc = [], [], [], [], [], []
    for a, b in itertools.pairwise(hs):
        dur = (b - a) * dt_s
        if not opt.min_stride_s <= dur <= opt.max_stride_s:
            rejected["stride duration out of range"] = rejected.get("stride duration out of range", 0) + 1
            continue
        if fallen is not None and fallen[a:b].any():
            rejected["a fall in the stride"] = rejected.get("a fall in the stride", 0) + 1
            continue
        k = np.searchsorted(to, a, side="right")
        if k >= len(to) or to[k] >= b:
            rejected["no toe off"] = rejected.get("no toe off", 0) + 1
            continue
        t_off = int(to[k])
        idx = np.arange(a, t_off, step)
        th = knee[idx]
        if opt.reference == "recorded" or normative is None:
            phys = ref[idx]
        else:
            phys = np.interp(100.0 * (idx - a) / (b - a), np.linspace(0, 100, CYCLE_POINTS), normative.mean_deg)
        err = phys - th
        if not np.all(np.isfinite(err)):
            rejected[REJECT_REFERENCE] = rejected.get(REJECT_REFERENCE, 0) + 1
            continue
        rmse.append(math.sqrt(float(np.mean(err * err))))   # eq. 19
        stride_s.append(dur)
        stance_pct.append(100.0 * (t_off - a) / (b - a))
        kc.append(_cycle(knee, a, b))
        tc.append(_cycle(tau, a, b))
        rc.append(_cycle(ref, a, b))
    shape = (0, CYCLE_POINTS)
    return TrialAnalysis(np.array(rmse), np.array(stride_s), np.array(stance_pct),
                         np.array(kc).reshape(-1, CYCLE_POINTS) if kc else np.empty(shape),
                         np.array(tc).reshape(-1, CYCLE_POINTS) if tc else np.empty(shape),
                         np.array(rc).reshape(-1, CYCLE_POINTS) if rc else np.empty(shape),
                         rejected, len(hs), n)


#: |tau_a| below this is no adaptive moment, Nm (as the dashboard's web/humrac.js).
TAU_A_ZERO_NM = 1e-3
#: Kinds of `humrac_shares`, in the order the report lists them.
HUMRAC_KINDS = ("active", "fading", "faded", "off")


def humrac_shares(records: np.ndarray) -> dict[str, float] | None:
    """What HuMRAC did over a trial, as shares (0-1) of its ticks; None if it was off throughout.

    ``active``: switched on with a finite reference; ``fading``: the reference invalid (or the
    switch off) while the last adaptive moment fades to zero; ``faded``: switched on, the
    reference invalid and no adaptive moment; ``off``: switched off, no adaptive moment.
    """
    if not len(records):
        return None
    on = (records["flags"].astype(np.int64) & int(Flag.HUMRAC)) != 0
    acting = np.abs(np.nan_to_num(records["tau_adaptive_nm"])) > TAU_A_ZERO_NM
    valid = np.isfinite(records["reference_knee_angle_deg"])
    if not (on.any() or acting.any()):
        return None
    n = len(records)
    active = on & valid
    fading = acting & ~active
    faded = on & ~valid & ~acting
    return {"active": np.count_nonzero(active) / n, "fading": np.count_nonzero(fading) / n,
            "faded": np.count_nonzero(faded) / n, "off": np.count_nonzero(~on & ~acting) / n}


def reference_failed(analysis: TrialAnalysis | None) -> bool:
    """Whether a trial's strides were lost mostly to a reference that was not finite (HuMRAC's
    CLME estimate outside its range): at least as many strides left out for it as counted."""
    if analysis is None:
        return False
    lost = analysis.rejected.get(REJECT_REFERENCE, 0)
    return lost > 0 and lost >= analysis.n_strides


def delta_pct(rmse_1: float | None, rmse_2: float | None) -> float | None:
    """Table IV's Delta %: 100 (RMSE_2 - RMSE_1) / RMSE_1 (None if either is missing)."""
    if rmse_1 is None or rmse_2 is None or rmse_1 == 0:
        return None
    return 100.0 * (rmse_2 - rmse_1) / rmse_1


def curve_stats(cycles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SD over strides of (n_strides, 101) curves (NaN when there are none)."""
    if not len(cycles):
        nan = np.full(CYCLE_POINTS, np.nan)
        return nan, nan
    return cycles.mean(axis=0), (cycles.std(axis=0, ddof=1) if len(cycles) > 1 else np.zeros(CYCLE_POINTS))
