"""Winter's (2009) recorded stride played back as the devices' kinematics, whatever the torque."""

from __future__ import annotations

from ...units import DEG_PER_RAD
from .physics import Kinematics


class Gait(Kinematics):
    """Periodic sagittal kinematics of both legs from Winter (2009) Table A.3 (right leg).

    One stride is the toe-off to toe-off cycle (0.987 s); the left leg is the same cycle
    half a stride later. ``walk=False`` gives quiet standing (segments vertical, foot flat).
    """

    SEGMENTS = ("foot", "leg", "thigh")

    def __init__(self, walk: bool = True, knee_locked_deg: float | None = None):
        from ...sim.gait import winter_a3  # numpy and scipy: only when a replay is built

        self.walk = walk
        self.knee_locked_deg = knee_locked_deg
        a3 = winter_a3()
        events = [i for i, e in enumerate(a3["event"]) if e == "TOR"]
        rows = slice(events[0], events[1] + 1)
        time_s = a3["time_s"][rows].tolist()
        self.t0 = time_s[0]
        self.period_s = time_s[-1] - self.t0
        self.t = [t - self.t0 for t in time_s]
        self.cols = {}
        for seg in self.SEGMENTS:
            for q in ("theta_deg", "omega_rad_s", "com_ax_m_s2", "com_ay_m_s2"):
                self.cols[f"{seg}_{q}"] = a3[f"{seg}_{q}"][rows].tolist()
        self.stand = {"foot": (self.cols["foot_theta_deg"][len(time_s) // 3], 0.0, 0.0, 0.0),
                      "leg": (90.0, 0.0, 0.0, 0.0), "thigh": (90.0, 0.0, 0.0, 0.0)}

        # resampled once at TABLE_DT_S so that a lookup is an index and one interpolation
        n = int(self.period_s / self.TABLE_DT_S)
        self._n = n
        self._tables = {}
        for seg in self.SEGMENTS:
            cols = [self.cols[f"{seg}_{q}"] for q in ("theta_deg", "omega_rad_s", "com_ax_m_s2", "com_ay_m_s2")]
            self._tables[seg] = [tuple(_interp_sorted(self.t, c, k * self.period_s / n) for c in cols)
                                 for k in range(n)]
        self._knee = [(a[0] - b[0], (a[1] - b[1]) * DEG_PER_RAD)
                      for a, b in zip(self._tables["thigh"], self._tables["leg"], strict=True)]

    TABLE_DT_S = 0.0005

    def _lookup(self, table: list, side: str, t_s: float):
        x = (t_s / self.period_s + (0.5 if side == "left" else 0.0)) * self._n
        i = int(x)
        w = x - i
        a = table[i % self._n]
        b = table[(i + 1) % self._n]
        return tuple(p + w * (q - p) for p, q in zip(a, b, strict=True))

    def segment(self, seg: str, side: str, t_s: float) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, com_ax_m_s2, com_ay_m_s2) of one segment at time ``t_s``."""
        if not self.walk:
            return self.stand[seg]
        return self._lookup(self._tables[seg], side, t_s)

    def knee(self, side: str, t_s: float) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) = thigh - shank."""
        if self.knee_locked_deg is not None:
            return self.knee_locked_deg, 0.0
        if not self.walk:
            return 0.0, 0.0
        return self._lookup(self._knee, side, t_s)


def _interp_sorted(t: list[float], x: list[float], at: float) -> float:
    i = 0
    while i < len(t) - 2 and t[i + 1] < at:
        i += 1
    w = (at - t[i]) / (t[i + 1] - t[i])
    return x[i] + w * (x[i + 1] - x[i])
