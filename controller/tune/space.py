"""What a tuning study varies: per-state gains of one impedance model, in a unit cube.

Each tuned field ``state<s>.<name>`` maps to a coordinate u in [0, 1] by
``value = lo + (hi - lo) * u**2`` (the square puts resolution near zero, where Table I's
dampings and reflex gains lie). The window [lo, hi] lies inside the field's safe bounds
(`controller.law.params.StateGains`) and always contains the start value; set-points and exit
thresholds are varied, when asked, within +-`THRESHOLD_SPAN_DEG` of the start. A candidate is
validated whole by `GainSchedule` before it is scored (`SearchSpace.schedule`). Every candidate
differs from the start by whole steps of its field's `RESOLUTION`, so what is walked is what
would be proposed (docs/tuning.md, "The search").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..errors import ParameterError
from ..law.params import (
    GTO_LOOP_GAIN_MAX,
    GainSchedule,
    StateGains,
    activation_peak_gain,
    field_bounds,
    merge_schedule,
    parse,
)

STATES = ("state1", "state2", "state3", "state4")
#: fields of each impedance model (eq. 1; eq. 2-4)
MODEL_FIELDS = {"viscimp": ("K", "B"), "neurimp": ("k_i", "b_i", "k_MS", "b_MS", "k_GTO")}
THRESHOLD_FIELDS = ("theta_set_deg", "exit_theta_deg", "exit_dtheta_deg_s")
#: the search window's upper end per field (inside the safe bound): stiffness Nm/deg, damping
#: Nms/deg; a window wider than a clinician would try wastes the evaluations
WINDOW_HI = {"K": 8.0, "k_i": 8.0, "k_MS": 8.0, "B": 0.3, "b_i": 0.3, "b_MS": 0.3}
THRESHOLD_SPAN_DEG = {"theta_set_deg": 10.0, "exit_theta_deg": 10.0, "exit_dtheta_deg_s": 20.0}
#: the smallest change of each field a study proposes: stiffness Nm/deg, damping Nms/deg, k_GTO -,
#: angles deg, rates deg/s. One step moves the knee moment by at most about 0.5 Nm at a 20 deg
#: excursion and 250 deg/s, the same step Table I is given in for stiffness
RESOLUTION = {"K": 0.01, "k_i": 0.01, "k_MS": 0.01, "B": 0.002, "b_i": 0.002, "b_MS": 0.002, "k_GTO": 0.005,
              "theta_set_deg": 0.5, "exit_theta_deg": 0.5, "exit_dtheta_deg_s": 0.5}


#: CMA-ES generations after the start a study needs before it can move from it (docs/tuning.md)
MIN_GENERATIONS = 3


def default_popsize(coordinates: int) -> int:
    """CMA-ES's default number of candidates per generation for ``coordinates`` tuned fields."""
    return 4 + int(3 * math.log(coordinates))


def minimum_evaluations(model: str, thresholds: bool = False) -> int:
    """The fewest evaluations that give CMA-ES `MIN_GENERATIONS` generations after the start (``model``'s gains)."""
    return 1 + MIN_GENERATIONS * default_popsize(len(SearchSpace(GainSchedule(), model, thresholds).coords))


def safe_bounds(name: str) -> tuple[float, float]:
    """The field's bounds in `StateGains` (k_GTO also within the GTO loop-gain limit)."""
    lo, hi = field_bounds(StateGains, name)
    if name == "k_GTO":
        hi = min(hi, 0.999 * GTO_LOOP_GAIN_MAX / activation_peak_gain())
    return lo, hi


@dataclass(frozen=True)
class Coordinate:
    """One tuned field: its window, the map's kind, and the start value."""

    state: str
    name: str
    lo: float
    hi: float
    start: float
    squared: bool

    @property
    def key(self) -> str:
        return f"{self.state}.{self.name}"

    def value(self, u: float) -> float:
        """The field's value at u: the start plus whole `RESOLUTION` steps, inside [lo, hi]."""
        u = min(1.0, max(0.0, u))
        v = self.lo + (self.hi - self.lo) * (u * u if self.squared else u)
        res = RESOLUTION[self.name]
        k = round((v - self.start) / res)
        while k > 0 and self.start + k * res > self.hi:
            k -= 1
        while k < 0 and self.start + k * res < self.lo:
            k += 1
        return round(self.start + k * res, 6)

    def unit(self, value: float) -> float:
        x = (value - self.lo) / (self.hi - self.lo)
        return math.sqrt(max(0.0, x)) if self.squared else x


class SearchSpace:
    """The coordinates of one study: ``model``'s gains in every state, and optionally the thresholds."""

    def __init__(self, start: GainSchedule, model: str, thresholds: bool = False):
        self.start = start
        self.model = model
        coords = []
        for s in STATES:
            g = getattr(start, s)   # pydantic fields read by the names in STATES and MODEL_FIELDS
            for name in MODEL_FIELDS[model]:
                lo, hi = safe_bounds(name)
                v = getattr(g, name)
                hi = min(hi, max(WINDOW_HI.get(name, hi), v))
                coords.append(Coordinate(s, name, lo, hi, v, squared=True))
            if thresholds:
                for name in THRESHOLD_FIELDS:
                    v = getattr(g, name)   # by the names in THRESHOLD_FIELDS
                    if v is None:
                        continue
                    lo, hi = safe_bounds(name)
                    span = THRESHOLD_SPAN_DEG[name]
                    coords.append(Coordinate(s, name, max(lo, v - span), min(hi, v + span), v, squared=False))
        self.coords: tuple[Coordinate, ...] = tuple(coords)

    def x0(self) -> dict[str, float]:
        """The start schedule in unit coordinates."""
        return {c.key: c.unit(c.start) for c in self.coords}

    def change(self, u: dict[str, float]) -> dict[str, dict[str, float]]:
        """The schedule change (the ``schedule`` of ``PUT /api/gains``) at unit coordinates ``u``."""
        out: dict[str, dict[str, float]] = {}
        for c in self.coords:
            out.setdefault(c.state, {})[c.name] = c.value(u[c.key])
        return out

    def schedule(self, change: dict[str, Any]) -> GainSchedule:
        """``start`` with ``change`` laid over, validated whole.

        Raises
        ------
        controller.errors.ParameterError
            If any field is out of its bounds or the thresholds' order breaks.
        """
        return parse(GainSchedule, merge_schedule(self.start, change, self.start.version))

    def describe(self) -> list[dict[str, Any]]:
        """Each coordinate's field, window and start value (for the study's record)."""
        return [{"field": c.key, "lo": c.lo, "hi": c.hi, "start": c.start} for c in self.coords]


def check_within_bounds(change: dict[str, Any]) -> None:
    """Raise `ParameterError` unless every field of ``change`` lies within its safe bounds."""
    problems = []
    for s, fields in change.items():
        for name, v in fields.items():
            lo, hi = safe_bounds(name)
            if v is not None and not (lo <= v <= hi):
                problems.append({"field": f"{s}.{name}", "value": v, "bound": f"{lo}..{hi}",
                                 "message": "outside the safe bounds"})
    if problems:
        raise ParameterError(problems)
