"""The IMUs' static tare, finished: check what a `StaticTare` collected, then apply it to all segments or none.

The plant collects (``AngelaaHardware.begin_tare``, then every tick's IMU samples into the
`controller.hw.estimation.StaticTare`); `apply_static_tare` refuses a tare with too few samples
or taken while the leg moved, and otherwise sets each filter's gyro bias and angle offset.
"""

from __future__ import annotations

from ..errors import PlantError
from .estimation import Inclination, StaticTare

#: A segment turning faster than this during a static tare moved: the tare is refused, deg/s.
TARE_MAX_RATE_DEG_S = 20.0


def apply_static_tare(tare: StaticTare | None, filters: dict[str, Inclination],
                      known_angle_deg: dict[str, float] | None, min_samples: int,
                      max_rate_deg_s: float) -> dict[str, dict]:
    """Apply ``tare`` to ``filters`` (IMU position -> filter), all segments or none.

    ``known_angle_deg`` defaults to every thigh and shank vertical (90 deg; feet are not tared
    unless given). Returns IMU position -> {gyro_bias_rad_s, angle_offset_deg, samples}; raises
    `PlantError`, with nothing changed, when ``tare`` is None, a segment has fewer than
    ``min_samples`` samples, or its gyro departed more than ``max_rate_deg_s`` from its mean.
    """
    if tare is None:
        raise PlantError("no tare was begun")
    if known_angle_deg is None:
        known_angle_deg = {n: 90.0 for n in filters if not n.startswith("foot")}
    for name in known_angle_deg:
        n = tare.count(name)
        if n < min_samples:
            raise PlantError(f"too few samples from IMU {name} during the tare ({n}, {min_samples} "
                             "needed): check that it streams; nothing was changed")
    for name in known_angle_deg:
        moved = tare.moved(name)
        if moved > max_rate_deg_s:
            raise PlantError(f"the leg moved during the tare ({name} turned at {moved:.0f} deg/s, "
                             f"limit {max_rate_deg_s:g}); nothing was changed: stand still and "
                             "tare again")
    return tare.apply(filters, known_angle_deg, min_samples)
