"""Sum-of-sinusoids knee moment perturbation (Sec. III-A2).

The paper gives: "sum-of-sinusoids moment perturbations (amplitude 15 Nm, maximum resultant
amplitude 36 Nm, maximum frequency 100 Hz)". Two readings, each a ``design`` of
`PerturbationSpec`, every value published with every result (measurements in docs/humrac.md):

``design="paper"`` (default): the text as written.

* **15 Nm per component, the resultant's maximum over the stance exactly 36 Nm.** With 15 Nm
  components the peak is at most 15 Nm times their number, so 36 Nm needs at least three.
* **Three components** (``n_components``): the fewest that can reach 36 Nm; with more, a 36 Nm
  peak would need phases chosen to cancel, against "sum of sinusoids".
* **Frequencies drawn per seed, log-uniform in [1 / T_stance, 100 Hz]**: 100 Hz is the paper's
  maximum; the lowest is one period per simulated stance (0.9 Hz for 1.11 s), since a slower
  component is a ramp over the stance rather than a sinusoid. Log-uniform: the paper names no
  band or spectrum, and equal probability per octave is the usual way to spread a few tones
  over two decades.
* **Phases drawn per seed**, then moved along the line between a drawn set whose peak is below
  36 Nm and one above it, by bisection, until the peak (found to 1e-9 relative by Newton steps
  on the continuous tau_pert) is 36 Nm within 1e-6 Nm: the one constraint the paper states,
  met exactly, with no choice based on the outcome.

These choices were fixed before any simulation was run with them. Components below a few hertz
can push the knee past the FSM's transition angles; that is a result (counted and reported by
`controller.sim.reproduce`), never a reason to drop a run.

``design="band"``: the earlier reading, kept for comparison. 15 Nm is the RMS of tau_pert and
36 Nm its peak (crest factor 2.4); every harmonic of 1 / T_stance in ``band_hz`` (default
8-30 Hz, the band in which the closed loops respond without leaving state 2), one amplitude for
all; a seeded random search for the phase set with crest factor closest to 2.4, the amplitude
then set so that the peak is exactly 36 Nm.

Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class PerturbationSpec(BaseModel):
    """How a perturbation is drawn (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    design: Literal["paper", "band"] = Field(
        default="paper", description="paper: 15 Nm per component, peak 36 Nm; band: 15 Nm RMS over 8-30 Hz harmonics")
    band_hz: tuple[float, float] | None = Field(
        default=None, description="lowest and highest frequency, Hz (None: paper 1/T_stance-100, band 8-30)")
    n_components: int = Field(default=3, ge=1, le=50, description="number of sinusoids (design paper)")
    amplitude_nm: float = Field(default=15.0, gt=0, le=100,
                                description="the paper's amplitude: per component (paper) or RMS (band), Nm")
    peak_nm: float = Field(default=36.0, gt=0, le=300, description="maximum resultant |tau_pert| over stance, Nm")
    phase_trials: int = Field(default=300, ge=2, le=100_000, description="phase sets drawn")

    @model_validator(mode="after")
    def _check(self) -> PerturbationSpec:
        if self.band_hz is not None:
            lo, hi = self.band_hz
            if not 0 < lo < hi <= 100:
                raise ValueError(f"band_hz must satisfy 0 < low < high <= 100 Hz (the paper's maximum), "
                                 f"got {self.band_hz}")
        if self.peak_nm < self.amplitude_nm:
            raise ValueError("peak_nm must be at least amplitude_nm")
        if self.design == "paper" and self.n_components * self.amplitude_nm < self.peak_nm:
            raise ValueError(f"{self.n_components} components of {self.amplitude_nm:g} Nm cannot reach a "
                             f"{self.peak_nm:g} Nm peak: raise n_components or amplitude_nm")
        return self

    def band_for(self, duration_s: float) -> tuple[float, float]:
        """The frequency band for a stance of ``duration_s``, Hz (``band_hz`` or the design's default)."""
        if self.band_hz is not None:
            return self.band_hz
        return (1.0 / duration_s, 100.0) if self.design == "paper" else (8.0, 30.0)


@dataclass(frozen=True)
class Perturbation:
    """tau_pert(t) = sum_i A sin(2 pi f_i t + phi_i), Nm, flexion positive (one amplitude A)."""

    design: str
    amplitude_nm: float
    frequencies_hz: tuple[float, ...]
    phases_rad: tuple[float, ...]
    peak_nm: float
    rms_nm: float
    seed: int

    def moment_nm(self, t_s: float) -> float:
        """Perturbation moment at time ``t_s``, Nm."""
        a = self.amplitude_nm
        pairs = zip(self.frequencies_hz, self.phases_rad, strict=True)
        return a * sum(math.sin(2 * math.pi * f * t_s + p) for f, p in pairs)

    def as_dict(self) -> dict:
        """Everything needed to recreate it."""
        return {"seed": self.seed, "design": self.design, "amplitude_nm": round(self.amplitude_nm, 4),
                "frequencies_hz": [round(f, 4) for f in self.frequencies_hz],
                "phases_rad": [round(p, 4) for p in self.phases_rad], "peak_nm": round(self.peak_nm, 6),
                "rms_nm": round(self.rms_nm, 3)}


def harmonics_hz(duration_s: float, spec: PerturbationSpec | None = None) -> np.ndarray:
    """The component frequencies: every harmonic of 1 / ``duration_s`` in ``spec.band_hz``, Hz."""
    spec = spec or PerturbationSpec(design="band")
    lo, hi = spec.band_for(duration_s)
    h = np.arange(math.ceil(lo * duration_s - 1e-9), math.floor(hi * duration_s + 1e-9) + 1)
    if h.size == 0:
        raise ValueError(f"no harmonic of 1/{duration_s:g} s lies in {(lo, hi)} Hz: widen band_hz")
    return h / duration_s


def _peak_unit(f: np.ndarray, ph: np.ndarray, duration_s: float) -> float:
    """max over [0, T] of |sum sin(2 pi f t + phi)|, refined by Newton steps on the derivative."""
    t = np.append(np.arange(0.0, duration_s, 2e-4), duration_s)
    w = 2 * np.pi * np.asarray(f)
    x = np.sin(np.outer(t, w) + ph).sum(axis=1)
    ti = t[np.argsort(-np.abs(x))[:8]]                     # the 8 largest samples, refined together
    for _ in range(20):
        a = np.outer(ti, w) + ph
        d1, d2 = (w * np.cos(a)).sum(axis=1), -(w * w * np.sin(a)).sum(axis=1)
        step = np.divide(d1, d2, out=np.zeros_like(d1), where=d2 != 0.0)
        ti = np.clip(ti - step, 0.0, duration_s)
    refined = np.abs(np.sin(np.outer(ti, w) + ph).sum(axis=1))
    return float(max(refined.max(), np.abs(x).max()))


@lru_cache(maxsize=256)          # a draw costs ~0.1-1 s; reproduce and the tests reuse the same seeds
def draw_perturbation(seed: int, duration_s: float, spec: PerturbationSpec | None = None,
                      dt_s: float = 0.001) -> Perturbation:
    """Draw a seeded perturbation for a stance of ``duration_s`` s (see the module docstring).

    ``dt_s``: the sampling step (s) of the band design's crest-factor search.
    """
    spec = spec or PerturbationSpec()
    if spec.design == "paper":
        return _draw_paper(seed, duration_s, spec)
    f = harmonics_hz(duration_s, spec)
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)
    arg = 2 * np.pi * np.outer(t, f)
    target = spec.peak_nm / spec.amplitude_nm
    best, best_err = None, math.inf
    for ph in rng.uniform(0, 2 * math.pi, (spec.phase_trials, f.size)):
        x = np.sin(arg + ph).sum(axis=1)
        err = abs(float(np.max(np.abs(x)) / np.sqrt(np.mean(x * x))) - target)
        if err < best_err:
            best, best_err = ph, err
    unit_peak = _peak_unit(f, best, duration_s)
    a = spec.peak_nm / unit_peak
    rms = a * float(np.sqrt(np.mean(np.sin(arg + best).sum(axis=1) ** 2)))
    return Perturbation(design="band", amplitude_nm=a, frequencies_hz=tuple(float(x) for x in f),
                        phases_rad=tuple(float(x) for x in best), peak_nm=spec.peak_nm, rms_nm=rms, seed=seed)


#: Frequency sets drawn per seed before giving up (a set whose components align within the stance
#: for every phase set cannot have a 36 Nm peak; it is redrawn).
_FREQUENCY_DRAWS = 200


def _draw_paper(seed: int, duration_s: float, spec: PerturbationSpec) -> Perturbation:
    """The paper design: log-uniform frequencies, phases bisected to the exact peak."""
    lo, hi = spec.band_for(duration_s)
    rng = np.random.default_rng(seed)
    target = spec.peak_nm / spec.amplitude_nm                 # peak of the unit-amplitude sum
    t = np.append(np.arange(0.0, duration_s, 2e-4), duration_s)
    for _ in range(_FREQUENCY_DRAWS):
        f = np.sort(np.exp(rng.uniform(math.log(lo), math.log(hi), spec.n_components)))
        arg = 2 * np.pi * np.outer(t, f)
        phases = rng.uniform(0, 2 * math.pi, (spec.phase_trials, f.size))
        # sin(a + phi) = sin a cos phi + cos a sin phi: every trial's sum in two matrix products
        peaks = np.abs(np.sin(arg) @ np.cos(phases).T + np.cos(arg) @ np.sin(phases).T).max(axis=0)
        lo_i = np.nonzero(peaks < 0.995 * target)[0]                     # margin: the grid under-reads
        hi_i = np.nonzero(peaks >= target)[0]
        if lo_i.size and hi_i.size:
            below = (peaks[lo_i].max(), phases[lo_i[np.argmax(peaks[lo_i])]])
            above = (peaks[hi_i].min(), phases[hi_i[np.argmin(peaks[hi_i])]])
            break
    else:
        raise ValueError(f"seed {seed}: no draw of {spec.n_components} frequencies in {lo:g}-{hi:g} Hz reaches "
                         f"a {spec.peak_nm:g} Nm peak from both sides; change n_components or amplitude_nm")
    a_ph, b_ph = below[1], above[1]
    s_lo, s_hi = 0.0, 1.0
    ph = b_ph
    for _ in range(50):
        s = 0.5 * (s_lo + s_hi)
        ph = a_ph + s * (b_ph - a_ph)
        p = _peak_unit(f, ph, duration_s)
        if abs(p - target) * spec.amplitude_nm < 1e-7:
            break
        s_lo, s_hi = (s, s_hi) if p < target else (s_lo, s)
    ph = np.mod(ph, 2 * math.pi)
    a = spec.amplitude_nm
    peak = a * _peak_unit(f, ph, duration_s)
    tt = np.arange(0.0, duration_s, 1e-5)                     # fine enough for 100 Hz
    rms = a * float(np.sqrt(np.mean(np.sin(2 * np.pi * np.outer(tt, f) + ph).sum(axis=1) ** 2)))
    return Perturbation(design="paper", amplitude_nm=a, frequencies_hz=tuple(float(x) for x in f),
                        phases_rad=tuple(float(x) for x in ph), peak_nm=peak, rms_nm=rms, seed=seed)
