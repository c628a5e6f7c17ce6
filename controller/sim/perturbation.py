"""Band-limited multisine knee moment perturbation (Sec. III-A2).

The paper gives: "sum-of-sinusoids moment perturbations (amplitude 15 Nm, maximum resultant
amplitude 36 Nm, maximum frequency 100 Hz)". It leaves open the number of components, their
frequencies and phases, and "amplitude 15 Nm" cannot mean 15 Nm per component together with
a 36 Nm peak once three or more components are spread over a band: over a stance their peak
approaches 15 Nm times the number of components whatever the phases. The reading here (every
choice a named field of `PerturbationSpec`, every value published with every result, the
measurements behind it in docs/humrac.md):

* **15 Nm is the RMS of tau_pert**, 36 Nm its peak: a crest factor of 36 / 15 = 2.4, that of
  a typical random-phase multisine. All components have the same amplitude
  A = 36 Nm / max_t |sum_i sin(2 pi f_i t + phi_i)| (about 4.2 Nm for the default band and stance),
  stated in every result; the RMS is then 36 Nm / crest factor, within a few per cent of
  15 Nm (also stated).
* **Band 8-30 Hz** (``band_hz``), below the paper's 100 Hz maximum. Measured with a single
  15 Nm tone on the stance simulation (gains x 5): below about 4 Hz the moment acts as a slow
  bias that pushes NeurImp past the 2->3 angle (an early FSM state change, RMSE 11 -> 15 deg);
  at 6-8 Hz it drives ViscImp's undamped state-2 resonance (B = 0) into states 3 and 4
  (RMSE 9 -> 22-32 deg); above 30 Hz the knee's inertia filters it out (< 0.01 deg). A
  perturbation with content there measures the FSM and a resonance, not disturbance
  rejection; 8-30 Hz is where the closed loops respond to a moment without leaving state 2.
* **Components: every harmonic of the stance's fundamental f_0 = 1 / T_stance in the band**
  (25 for 1.11 s): harmonics make tau_pert periodic over the stance, so its peak is a
  property of the phases alone, and taking all of them gives a flat spectrum over the band;
  a seed draws only the phases.
* **Phases**: a seeded random search for the set whose crest factor (over the stance sampled
  every ``dt_s``) is closest to 2.4; the peak is then found to 1e-9 relative by Newton steps
  on the continuous tau_pert, and A set so that it is exactly ``peak_nm``.

Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class PerturbationSpec(BaseModel):
    """How a perturbation is drawn (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    band_hz: tuple[float, float] = Field(default=(8.0, 30.0), description="lowest and highest frequency, Hz")
    rms_nm: float = Field(default=15.0, gt=0, le=100, description="target RMS of tau_pert (the paper's amplitude), Nm")
    peak_nm: float = Field(default=36.0, gt=0, le=300, description="maximum resultant |tau_pert| over stance, Nm")
    phase_trials: int = Field(default=300, ge=1, le=100_000, description="phase sets tried")

    @model_validator(mode="after")
    def _check(self) -> PerturbationSpec:
        lo, hi = self.band_hz
        if not 0 < lo < hi <= 100:
            raise ValueError(f"band_hz must satisfy 0 < low < high <= 100 Hz (the paper's maximum), got {self.band_hz}")
        if self.peak_nm < self.rms_nm:
            raise ValueError("peak_nm must be at least rms_nm")
        return self


@dataclass(frozen=True)
class Perturbation:
    """tau_pert(t) = sum_i A sin(2 pi f_i t + phi_i), Nm, flexion positive (one amplitude A)."""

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
        return {"seed": self.seed, "amplitude_nm": round(self.amplitude_nm, 4),
                "frequencies_hz": [round(f, 4) for f in self.frequencies_hz],
                "phases_rad": [round(p, 4) for p in self.phases_rad], "peak_nm": round(self.peak_nm, 6),
                "rms_nm": round(self.rms_nm, 3)}


def harmonics_hz(duration_s: float, spec: PerturbationSpec | None = None) -> np.ndarray:
    """The component frequencies: every harmonic of 1 / ``duration_s`` in ``spec.band_hz``, Hz."""
    spec = spec or PerturbationSpec()
    lo, hi = spec.band_hz
    h = np.arange(math.ceil(lo * duration_s - 1e-9), math.floor(hi * duration_s + 1e-9) + 1)
    if h.size == 0:
        raise ValueError(f"no harmonic of 1/{duration_s:g} s lies in {spec.band_hz} Hz: widen band_hz")
    return h / duration_s


def _peak_unit(f: np.ndarray, ph: np.ndarray, duration_s: float) -> float:
    """max over [0, T] of |sum sin(2 pi f t + phi)|, refined by Newton steps on the derivative."""
    t = np.arange(0.0, duration_s, 2e-4)
    x = np.sin(2 * np.pi * np.outer(t, f) + ph).sum(axis=1)
    best = 0.0
    for i in np.argsort(-np.abs(x))[:8]:
        ti = t[i]
        for _ in range(20):
            w = 2 * np.pi * f
            d1 = float(np.sum(w * np.cos(w * ti + ph)))
            d2 = float(-np.sum(w * w * np.sin(w * ti + ph)))
            if d2 == 0.0:
                break
            ti = min(max(ti - d1 / d2, 0.0), duration_s)
        best = max(best, abs(float(np.sum(np.sin(2 * np.pi * f * ti + ph)))), abs(float(x[i])))
    return best


def draw_perturbation(seed: int, duration_s: float, spec: PerturbationSpec | None = None,
                      dt_s: float = 0.001) -> Perturbation:
    """Draw a seeded perturbation for a stance of ``duration_s`` (see the module docstring)."""
    spec = spec or PerturbationSpec()
    f = harmonics_hz(duration_s, spec)
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)
    arg = 2 * np.pi * np.outer(t, f)
    target = spec.peak_nm / spec.rms_nm
    best, best_err = None, math.inf
    for ph in rng.uniform(0, 2 * math.pi, (spec.phase_trials, f.size)):
        x = np.sin(arg + ph).sum(axis=1)
        err = abs(float(np.max(np.abs(x)) / np.sqrt(np.mean(x * x))) - target)
        if err < best_err:
            best, best_err = ph, err
    unit_peak = _peak_unit(f, best, duration_s)
    a = spec.peak_nm / unit_peak
    rms = a * float(np.sqrt(np.mean(np.sin(arg + best).sum(axis=1) ** 2)))
    return Perturbation(amplitude_nm=a, frequencies_hz=tuple(float(x) for x in f),
                        phases_rad=tuple(float(x) for x in best), peak_nm=spec.peak_nm, rms_nm=rms, seed=seed)
