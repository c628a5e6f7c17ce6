"""IMU estimation: complementary-filter inclination, static tare, gait events on Winter (2009)."""

from __future__ import annotations

import math
import random

import pytest

from controller.hw.emulators.replay import Gait
from controller.hw.estimation import GaitEvents, Inclination, StaticTare
from controller.units import G_M_S2


def _imu(theta_deg, omega_rad_s, ax=0.0, ay=0.0):
    """What the sensor reads for a segment at theta with COM acceleration (ax, ay) m/s^2."""
    phi = math.radians(theta_deg)
    fx, fy = ax / G_M_S2, ay / G_M_S2 + 1.0
    return omega_rad_s, fx * math.cos(phi) + fy * math.sin(phi), -fx * math.sin(phi) + fy * math.cos(phi)


def test_static_angle_and_gyro_bias_then_tare():
    f = Inclination(tau_s=1.0)
    for _ in range(5000):
        f.update(*_imu(60.0, 0.05), 1e-3)  # 0.05 rad/s of gyro bias
    assert abs(f.angle_deg - 60.0) < 0.05 * 1.0 * 57.3 * 1.1  # bias x tau, bounded
    assert abs(f.angle_deg - 60.0) > 0.5  # ... and really there
    tare = StaticTare()
    for _ in range(200):
        tare.add("s", *_imu(60.0, 0.05))
    out = tare.apply({"s": f}, {"s": 60.0})
    assert out["s"]["gyro_bias_rad_s"] == pytest.approx(0.05)
    for _ in range(3000):
        f.update(*_imu(60.0, 0.05), 1e-3)
    assert f.angle_deg == pytest.approx(60.0, abs=0.05)


def test_tare_offset_corrects_a_tilted_mounting():
    f = Inclination()
    tare = StaticTare()
    for _ in range(50):
        tare.add("thigh", *_imu(95.0, 0.0))  # sensor mounted 5 deg off the segment axis
    assert tare.apply({"thigh": f}, {"thigh": 90.0}) == {}  # too few samples: unchanged
    for _ in range(100):
        tare.add("thigh", *_imu(95.0, 0.0))
    tare.apply({"thigh": f}, {"thigh": 90.0})
    f.update(*_imu(95.0, 0.0), 1e-3)
    assert f.angle_deg == pytest.approx(90.0, abs=1e-6)


def test_tracks_fast_motion_and_ignores_non_finite():
    f = Inclination(tau_s=0.5)
    rng = random.Random(1)
    worst = 0.0
    for k in range(4000):
        t = k * 1e-3
        th = 90 + 30 * math.sin(2 * math.pi * t)
        om = math.radians(30 * 2 * math.pi * math.cos(2 * math.pi * t))
        g, ax, ay = _imu(th, om)
        f.update(g, ax + rng.gauss(0, 0.02), ay + rng.gauss(0, 0.02), 1e-3)
        if k > 500:
            worst = max(worst, abs(f.angle_deg - th))
    assert worst < 1.0
    before = f.angle_deg
    assert f.update(math.nan, 0.0, 1.0, 1e-3) == before


@pytest.mark.parametrize("seg,rms_max_deg", [("thigh", 3.5), ("leg", 5.5)])
def test_winter_segments_with_real_accelerations(seg, rms_max_deg):
    # the accelerometer sees the segment's linear acceleration too: that, not drift, bounds
    # the error of a complementary filter in gait (a few degrees, as in Seel et al. 2014)
    gait = Gait(walk=True)
    f = Inclination(tau_s=2.0)
    sq = n = 0
    for k in range(8000):  # eight strides at 1 kHz
        th, om, ax, ay = gait.segment(seg, "right", k * 1e-3)
        f.update(*_imu(th, om, ax, ay), 1e-3)
        if k > 3000:
            sq += (f.angle_deg - th) ** 2
            n += 1
    assert math.sqrt(sq / n) < rms_max_deg


def test_gait_events_on_winter_foot():
    gait = Gait(walk=True)
    T = gait.period_s
    ev = GaitEvents()
    hs, to = [], []
    for k in range(int(4 * T * 1000)):
        t = k * 1e-3
        ev.update(gait.segment("foot", "right", t)[1], 1e-3)
        if ev.heel_strike:
            hs.append(t % T)
        if ev.toe_off:
            to.append(t % T)
    assert len(hs) >= 3 and len(to) >= 3
    hcr = 0.386  # Winter's heel contact, right, s after toe off (the stride starts at TOR)
    for t in hs:
        assert abs(t - hcr) < 0.030
    for t in to:
        assert min(t, T - t) < 0.030


def test_gait_events_ignore_standing_and_nan():
    ev = GaitEvents()
    rng = random.Random(2)
    for _ in range(5000):
        ev.update(rng.gauss(0, 0.2), 1e-3)
        assert not (ev.heel_strike or ev.toe_off)
    ev.update(math.nan, 1e-3)
    assert not (ev.heel_strike or ev.toe_off)
