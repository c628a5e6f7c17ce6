"""The tuning objective: one scored walk of the virtual patient, and the cost of its metrics.

A walk task is a plain dict (so a process pool and Ray ship it alike); `evaluate` runs it with
`controller.sim.patient.run_walk` and returns its metrics and `cost`. A walk is deterministic
for its task: the same task gives the same floats on any worker.

The cost of one walk, in degrees of stance RMSE (docs/tuning.md explains each weight)::

    cost = stance RMSE (deg, mean over strides)
         + W_FALL * falls
         + W_CYCLES * max(0, 1 - full cycles share) + W_CYCLES_SHORT * max(0, CYCLES_MIN - share)
         + W_HIP * hip effort (Nm/kg, RMS of both hips)
         + W_TORQUE * share of ticks the safety layer clipped the torque or its rate (%)
         + W_IMPACT * terminal impact share

and, in a study, ``W_HIP_EXCESS`` per Nm/kg of hip effort above the start schedule's on the same
seed (`add_hip_excess`): a proposal should not make the patient compensate more than the schedule
it replaces.
"""

from __future__ import annotations

import math
from importlib.metadata import version
from typing import Any

import numpy as np

#: weights of the cost terms (units: deg per unit of the term)
W_FALL = 30.0
W_CYCLES = 20.0
W_CYCLES_SHORT = 200.0
CYCLES_MIN = 0.95
W_HIP = 5.0
W_TORQUE = 0.5
W_IMPACT = 5.0
W_HIP_EXCESS = 50.0
#: the cost of a walk that produced no stance RMSE (no complete stride), deg
NO_STRIDE_COST = 60.0
#: the height and mass of the tuning seeds, as factors of the patient's: the centre, then the
#: corners of the +-5 % band (seed k takes entry k mod 5)
BAND = 0.05
TUNING_DESIGN = ((0.0, 0.0), (BAND, -BAND), (-BAND, BAND), (BAND, BAND), (-BAND, -BAND))
#: held-out seeds start here (never used for tuning); their factors are drawn uniformly in the band
HELDOUT_SEED0 = 1000
#: a walk's result carries the version it ran on (a Ray worker on another version is refused)
_VERSION = version("kneetune")


def body_factors(seed: int) -> tuple[float, float]:
    """The (height, mass) factors of ``seed``: the fixed design for tuning seeds, uniform for held-out ones."""
    if seed < HELDOUT_SEED0:
        dh, dm = TUNING_DESIGN[seed % len(TUNING_DESIGN)]
    else:
        dh, dm = np.random.default_rng(seed).uniform(-BAND, BAND, 2)
    return 1.0 + float(dh), 1.0 + float(dm)


def walk_task(mode: str, height_m: float, mass_kg: float, seed: int, seconds: float,
              gains: dict[str, Any], key: tuple = ()) -> dict[str, Any]:
    """One walk to score: the patient scaled by ``seed``'s factors, on ``gains`` (a full schedule as JSON)."""
    fh, fm = body_factors(seed)
    return {"mode": mode, "height_m": round(height_m * fh, 4), "mass_kg": round(mass_kg * fm, 3), "seed": seed,
            "seconds": seconds, "gains": gains, "key": key}


def cost(m: dict[str, Any]) -> float:
    """The cost of one walk's metrics (see the module docstring), deg."""
    rmse = m["stance_rmse_deg"]["mean"]
    c = NO_STRIDE_COST if rmse is None else float(rmse)
    frac = m["full_cycle_fraction"]
    c += W_FALL * m["falls"]
    c += W_CYCLES * max(0.0, 1.0 - frac) + W_CYCLES_SHORT * max(0.0, CYCLES_MIN - frac)
    c += W_HIP * m["hip_effort_nm_kg"]
    c += W_TORQUE * m["torque_limited_pct"]
    c += W_IMPACT * (m["terminal_impact_fraction"] or 0.0)
    return c if math.isfinite(c) else 1e6


def add_hip_excess(walks: list[dict[str, Any]], start_hip_by_seed: dict[int, float]) -> None:
    """Add ``W_HIP_EXCESS`` x the hip effort above the start's on the same seed to each walk's cost."""
    for w in walks:
        base = start_hip_by_seed.get(w["key"][1])
        if base is not None:
            w["cost"] += W_HIP_EXCESS * max(0.0, w["hip_effort_nm_kg"] - base)


#: the metrics a scored walk returns (the rest of run_walk's dict stays on the worker)
KEPT = ("falls", "full_cycle_fraction", "hip_effort_nm_kg", "hip_time_at_limit_pct", "knee_torque_peak_nm",
        "knee_torque_rate_p99_nm_s", "torque_limited_pct", "terminal_impact_fraction", "heel_first_fraction",
        "strides", "mean_speed_m_s")


def evaluate(task: dict[str, Any]) -> dict[str, Any]:
    """Run one walk task; its key, cost and the metrics of `KEPT` (stance RMSE as its mean, deg)."""
    from ..sim.patient import PatientOptions, run_walk

    opts = PatientOptions(subject=None, height_m=task["height_m"], mass_kg=task["mass_kg"], seed=task["seed"])
    m = run_walk(task["mode"], task["seconds"], opts, gains=task["gains"])
    out = {k: m[k] for k in KEPT}
    out["stance_rmse_deg"] = m["stance_rmse_deg"]["mean"]
    out["cost"] = cost(m)
    out["key"] = task["key"]
    out["version"] = _VERSION
    return out
