"""Gaussian sensor noise on a simulated plant's frame, drawn in blocks outside the tick's hot path."""

from __future__ import annotations

import numpy as np


class SensorNoise:
    """Noise on the prosthetic side's knee and thigh angle (deg) and rate (deg/s), 1 sd each.

    Draws from ``rng`` (shared with the plant's other seeded draws, so the sequence is the
    plant's) in blocks of 4096 ticks, handed out as plain floats: no numpy per tick.
    """

    __slots__ = ("_rng", "_buf", "_i", "angle_deg", "rate_deg_s")

    def __init__(self, rng: np.random.Generator, angle_deg: float, rate_deg_s: float):
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0
        self.angle_deg, self.rate_deg_s = angle_deg, rate_deg_s

    def apply(self, knee_deg: float, dknee_deg_s: float, thigh_deg: float,
              dthigh_deg_s: float) -> tuple[float, float, float, float]:
        """The four channels with this tick's noise added."""
        i = self._i
        if i + 4 > len(self._buf):
            self._buf = self._rng.standard_normal(4 * 4096).tolist()   # refilled every 4096 ticks
            i = 0
        self._i = i + 4
        n, a, r = self._buf, self.angle_deg, self.rate_deg_s
        return knee_deg + a * n[i], dknee_deg_s + r * n[i + 1], thigh_deg + a * n[i + 2], dthigh_deg_s + r * n[i + 3]
