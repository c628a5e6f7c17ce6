"""Every `controller.runtime.plant.Plant` passes the same conformance test (registry: tests/support/plants.py)."""

from __future__ import annotations

import itertools
import math
import time

import pytest

from controller.law.frames import Command, DriveMode, SensorFrame
from controller.runtime.plant import Plant

from ...support.plants import PLANT_FACTORIES

#: Fields that may be NaN by contract (not measured / to be estimated by CLME; the whole-body
#: pose only a simulated patient has).
MAY_BE_NAN = {"knee_torque_nm", "reference_knee_angle_deg", "reference_knee_velocity_deg_s",
              "hip_height_m", "trunk_angle_deg", "foot_angle_deg", "sound_foot_angle_deg"}


@pytest.fixture(params=[f for _, f in PLANT_FACTORIES], ids=[n for n, _ in PLANT_FACTORIES])
def plant(request):
    p = request.param()
    yield p
    p.stop()


def _tick(plant, cmd, n):
    frames_t = []
    t_next = time.monotonic()
    for _ in range(n):
        f = plant.read()
        frames_t.append(f.t_ns)
        plant.write(cmd)
        t_next += 0.001
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    return f, frames_t


def test_protocol_and_kind(plant):
    assert isinstance(plant, Plant)
    assert plant.kind in ("sim", "hardware")


def test_read_write_stop(plant):
    plant.start()
    cmd = Command()
    f, ts = _tick(plant, cmd, 100)
    assert isinstance(f, SensorFrame)
    assert all(b > a for a, b in itertools.pairwise(ts)), "t_ns must advance every read"
    for name in SensorFrame.__slots__:
        v = getattr(f, name)
        if isinstance(v, float) and name not in MAY_BE_NAN:
            assert math.isfinite(v), f"{name} = {v}"
    assert isinstance(f.heel_strike, bool) and isinstance(f.toe_off, bool)
    assert isinstance(f.board_estop, bool) and isinstance(f.fallen, bool)
    assert isinstance(f.falls, int) and f.falls >= 0 and isinstance(f.contacts, int) and -1 <= f.contacts <= 15
    assert 0 < f.knee_t_ns <= f.t_ns and 0 < f.imu_t_ns <= f.t_ns
    # every mode is accepted, and a non-finite torque neither raises nor reaches the plant as such
    for mode, tau in ((DriveMode.TORQUE, 2.0), (DriveMode.TORQUE, math.nan), (DriveMode.OFF, 0.0),
                      (DriveMode.PASSIVE_DAMPING, 0.0)):
        cmd.mode = mode
        cmd.knee_torque_nm = tau
        f, _ = _tick(plant, cmd, 20)
        assert math.isfinite(f.knee_angle_deg)
    plant.stop()
    plant.stop()  # idempotent


def test_stop_without_start_is_harmless(plant):
    plant.stop()
    plant.stop()
