"""Small helpers shared by the tests."""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable

from controller.law.frames import SensorFrame

MS = 1_000_000


def frame(t_ms: float = 0.0, theta: float = 0.0, dtheta: float = 0.0, **fields) -> SensorFrame:
    """A fresh, valid sensor frame at ``t_ms`` (all sample times equal to the frame time)."""
    f = SensorFrame()
    f.t_ns = f.knee_t_ns = f.imu_t_ns = int(t_ms * MS)
    f.knee_angle_deg = theta
    f.knee_velocity_deg_s = dtheta
    for k, v in fields.items():
        setattr(f, k, v)
    return f


def bytes_kept(run: Callable[[], object]) -> int:
    """Bytes still allocated (by file, growth only) after ``run()``, measured with tracemalloc."""
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    run()
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    return sum(s.size_diff for s in snap1.compare_to(snap0, "filename") if s.size_diff > 0)
