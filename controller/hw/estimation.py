"""Estimation from the IMUs: segment inclination, gait events, static tare.

Real-time code: plain floats, no allocation after construction, no exceptions for bad data
(a non-finite input leaves the estimate unchanged).

Sensor frame (every IMU): x along the segment toward its proximal end, z normal to the
sagittal plane so that gyro z is the segment's angular velocity, counter-clockwise positive
in Winter's convention (walking toward +x, seen from the subject's right). A still segment at
absolute angle phi then reads specific force (sin phi, cos phi) g in (x, y).

References
----------
Seel, Raisch, Schauer (2014), "IMU-based joint angle measurement for gait analysis", Sensors
14(4): inclination from gyroscope integration corrected by the accelerometer's gravity
direction, the weighting trading gyro drift against acceleration disturbances.
Jasiewicz et al. (2006), "Gait event detection using linear accelerometers or angular velocity
transducers in able-bodied and spinal-cord injured individuals", Gait & Posture 24(4):
events from the sagittal angular velocity of the foot.
"""

from __future__ import annotations

import math

from ..units import DEG_PER_RAD


class Inclination:
    """Complementary filter for the absolute sagittal angle of one segment (after Seel 2014).

    ``phi <- phi + omega dt``, then ``phi <- phi + (dt / tau) (phi_acc - phi)`` with
    ``phi_acc = atan2(a_x, a_y)``: the gyro dominates above ``1 / (2 pi tau)`` Hz, the
    accelerometer's gravity direction below.

    Parameters
    ----------
    tau_s : float
        Crossover time constant, s.
    """

    __slots__ = ("tau_s", "angle_deg", "velocity_deg_s", "gyro_bias_rad_s", "angle_offset_deg",
                 "initialised", "updates")

    def __init__(self, tau_s: float = 1.0):
        self.tau_s = tau_s
        self.angle_deg = math.nan
        self.velocity_deg_s = math.nan
        self.gyro_bias_rad_s = 0.0
        self.angle_offset_deg = 0.0
        self.initialised = False
        self.updates = 0

    def update(self, gyro_z_rad_s: float, accel_x_g: float, accel_y_g: float, dt_s: float) -> float:
        """Fuse one sample; returns the angle, deg (NaN until the first valid sample)."""
        if not (math.isfinite(gyro_z_rad_s) and math.isfinite(accel_x_g) and math.isfinite(accel_y_g)):
            return self.angle_deg
        omega_deg_s = (gyro_z_rad_s - self.gyro_bias_rad_s) * DEG_PER_RAD
        acc_deg = math.atan2(accel_x_g, accel_y_g) * DEG_PER_RAD + self.angle_offset_deg
        if not self.initialised:
            self.angle_deg = acc_deg
            self.initialised = True
        else:
            dt_s = min(max(dt_s, 0.0), 0.1)
            phi = self.angle_deg + omega_deg_s * dt_s
            err = acc_deg - phi
            err -= 360.0 * round(err / 360.0)  # shortest way round
            self.angle_deg = phi + (dt_s / (self.tau_s + dt_s)) * err
        self.velocity_deg_s = omega_deg_s
        self.updates += 1
        return self.angle_deg


class StaticTare:
    """Static calibration: the subject stands still in a known posture for a moment.

    Feed raw samples with `add`; `apply` sets each filter's gyro bias (mean gyro) and angle
    offset (known angle minus mean accelerometer angle) and re-initialises it. `moved` says how
    far the gyro strayed from its mean, so a tare taken while the leg moved can be refused.
    ``add`` runs in the tick: it allocates only for the first sample of a segment.
    """

    def __init__(self):
        # per segment: sum of gyro, accel x, accel y, count, largest and smallest gyro
        self._sums: dict[str, list[float]] = {}

    def add(self, name: str, gyro_z_rad_s: float, accel_x_g: float, accel_y_g: float) -> None:
        """One raw sample of segment ``name`` (non-finite samples are ignored)."""
        if not (math.isfinite(gyro_z_rad_s) and math.isfinite(accel_x_g) and math.isfinite(accel_y_g)):
            return
        s = self._sums.get(name)
        if s is None:
            s = self._sums[name] = [0.0, 0.0, 0.0, 0, gyro_z_rad_s, gyro_z_rad_s]
        s[0] += gyro_z_rad_s
        s[1] += accel_x_g
        s[2] += accel_y_g
        s[3] += 1
        if gyro_z_rad_s > s[4]:
            s[4] = gyro_z_rad_s
        elif gyro_z_rad_s < s[5]:
            s[5] = gyro_z_rad_s

    def count(self, name: str) -> int:
        """Samples collected for ``name``."""
        s = self._sums.get(name)
        return int(s[3]) if s is not None else 0

    def moved(self, name: str) -> float:
        """Largest departure of ``name``'s gyro from its mean over the tare, deg/s (0 without samples)."""
        s = self._sums.get(name)
        if s is None or not s[3]:
            return 0.0
        mean = s[0] / s[3]
        return max(s[4] - mean, mean - s[5]) * DEG_PER_RAD

    def apply(self, filters: dict[str, Inclination], known_angle_deg: dict[str, float],
              min_samples: int = 100) -> dict[str, dict]:
        """Set bias and offset of every filter with enough samples; return what was set.

        Parameters
        ----------
        filters : dict of name -> Inclination
        known_angle_deg : dict of name -> float
            Absolute angle of each segment in the tare posture, deg (90 = vertical).
        min_samples : int
            Segments with fewer samples are left unchanged.
        """
        out = {}
        for name, f in filters.items():
            s = self._sums.get(name)
            if s is None or s[3] < min_samples or name not in known_angle_deg:
                continue
            n = s[3]
            acc_deg = math.atan2(s[1] / n, s[2] / n) * DEG_PER_RAD
            f.gyro_bias_rad_s = s[0] / n
            f.angle_offset_deg = known_angle_deg[name] - acc_deg
            f.initialised = False
            out[name] = {"gyro_bias_rad_s": f.gyro_bias_rad_s, "angle_offset_deg": f.angle_offset_deg,
                         "samples": int(n)}
        return out


class GaitEvents:
    """Heel strike and toe off from the foot's sagittal angular velocity (after Jasiewicz 2006).

    In Winter's convention the foot rotates clockwise (omega < 0) in push-off, counter-clockwise
    (omega > 0, large) through mid-swing, and clockwise again as it lands. Causal version:

    - **toe off**: in stance, omega fell below ``-push_off_rad_s`` and then rose
      ``hysteresis_rad_s`` above its minimum: the push-off trough is past.
    - **heel strike**: in swing, after the mid-swing peak (omega > ``swing_rad_s``), omega
      falls below ``-landing_rad_s``: the foot has turned and is landing.

    The defaults place both events within one Winter (2009) frame (14 ms) of the force-plate
    events of his normal-speed stride; they are per-subject settings.

    Each phase lasts at least ``min_phase_s``, which rejects double detections.
    """

    __slots__ = ("swing_rad_s", "push_off_rad_s", "hysteresis_rad_s", "landing_rad_s",
                 "min_phase_s", "in_swing",
                 "_extreme", "_peak_seen", "_phase_s", "heel_strike", "toe_off", "strides")

    def __init__(self, swing_rad_s: float = 2.0, push_off_rad_s: float = 3.0,
                 hysteresis_rad_s: float = 3.0, landing_rad_s: float = 2.5,
                 min_phase_s: float = 0.15):
        self.swing_rad_s = swing_rad_s
        self.push_off_rad_s = push_off_rad_s
        self.hysteresis_rad_s = hysteresis_rad_s
        self.landing_rad_s = landing_rad_s
        self.min_phase_s = min_phase_s
        # start as if in swing: the first event is a heel strike after a real mid-swing peak,
        # so the unknown phase at start-up cannot fake a toe off
        self.in_swing = True
        self._extreme = 0.0
        self._peak_seen = False
        self._phase_s = 0.0
        self.heel_strike = False
        self.toe_off = False
        self.strides = 0

    def update(self, omega_rad_s: float, dt_s: float) -> None:
        """One sample of foot angular velocity; sets ``heel_strike`` / ``toe_off`` for this sample."""
        self.heel_strike = False
        self.toe_off = False
        if not math.isfinite(omega_rad_s):
            return
        self._phase_s += dt_s
        if self._phase_s < self.min_phase_s:
            return
        if not self.in_swing:
            if omega_rad_s < self._extreme:
                self._extreme = omega_rad_s
            elif self._extreme < -self.push_off_rad_s and omega_rad_s > self._extreme + self.hysteresis_rad_s:
                self.toe_off = True
                self.in_swing = True
                self._peak_seen = False
                self._extreme = 0.0
                self._phase_s = 0.0
        else:
            if omega_rad_s > self.swing_rad_s:
                self._peak_seen = True
            elif self._peak_seen and omega_rad_s < -self.landing_rad_s:
                self.heel_strike = True
                self.in_swing = False
                self._extreme = 0.0
                self._phase_s = 0.0
                self.strides += 1
