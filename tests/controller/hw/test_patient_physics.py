"""The emulated ANGELAA devices on their default physics: the virtual patient (`PatientGait`).

The board's series-elastic actuator drives the patient's prosthetic knee; the encoder and the
six IMUs report the patient's body. Checked here: the segments the IMUs report are the
patient's own (in process, against the MuJoCo state), the actuator's torque moves the
patient's knee (passive damping vs an unpowered joint), and `AngelaaHardware` on real ptys
reads the patient's knee and thigh under the real tick, with the patient's falls in the truth.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from controller import law
from controller.hw.emulators import emulated_profile
from controller.hw.emulators.coupled import PatientGait
from controller.hw.emulators.rig import build_devices
from controller.hw.testing import emulated_plant
from controller.law.params import ControllerConfig
from controller.sim.patient import body as B

from ...support.realtime import host_realtime


def test_segments_are_the_patients():
    g = PatientGait("right")
    for _ in range(400):
        g.step(0.0)
    q = g.patient.data.qpos
    thigh = math.degrees(math.pi / 2 + q[B.Q_PITCH] + q[B.Q_P_HIP])
    shank = thigh - math.degrees(q[B.Q_P_KNEE])
    sound_thigh = math.degrees(math.pi / 2 + q[B.Q_PITCH] + q[B.Q_S_HIP])
    assert g.segment("thigh", "right")[0] == pytest.approx(thigh)
    assert g.segment("leg", "right")[0] == pytest.approx(shank)
    assert g.segment("thigh", "left")[0] == pytest.approx(sound_thigh)
    assert g.knee("right")[0] == pytest.approx(math.degrees(q[B.Q_P_KNEE]))
    for seg in ("thigh", "leg", "foot"):
        for side in ("right", "left"):
            th, w, ax, ay = g.segment(seg, side)
            assert all(math.isfinite(v) for v in (th, w, ax, ay))
            assert abs(w) < 30 and math.hypot(ax, ay) < 200       # rad/s, m/s^2: a body, not noise
    # the foot as Winter's toe-to-ankle segment: a flat foot reads ~160 deg, not 0
    assert 150 < math.degrees(g.foot_flat_rad) < 170
    sole = math.degrees(q[B.Q_PITCH] + q[B.Q_S_HIP] - q[B.Q_S_KNEE] + q[B.Q_S_ANKLE])   # flat 0, toe up > 0
    assert g.segment("foot", "left")[0] == pytest.approx(sole + math.degrees(g.foot_flat_rad))


def test_the_boards_actuator_drives_the_patients_knee():
    """The same patient with and without the board's passive damping (shorted motor behind the
    spring, as after an e-stop) moves its knee differently, and the torque the patient's knee
    receives is the board's spring torque: a replay would move the same whatever the drive."""
    knees = {}
    for damping in (True, False):
        board = build_devices(emulated_profile("/nonexistent"), True, None, "patient")["board"]
        assert isinstance(board.gait, PatientGait)
        board.b_pd = board.b_pd if damping else 0.0
        board.boot(0.0)
        knees[damping], applied, spring = [], [], []
        for k in range(1, 1501):
            board.tick(k * 1e-3)
            knees[damping].append(board.knee_deg)
            applied.append(board.gait.torque_nm)     # the mean over the step's four SEA sub-steps
            spring.append(board.true_torque_nm)      # the spring at the step's end
        assert board.gait.steps >= 1500          # 1 ms steps up to 1.5 s of rig time
        assert np.median(np.abs(np.subtract(applied, spring))) < 1.0 and np.corrcoef(applied, spring)[0, 1] > 0.95
    assert np.max(np.abs(np.subtract(knees[True], knees[False]))) > 5.0


def test_the_imus_measure_the_patients_segments():
    """The emulated IMUs' gyro integrates to the patient's thigh and shank angles (up to its
    first fall: being set back standing is a jump no gyro sees), and their specific force fused
    as the hardware plant fuses it stays near them. The fusion errs by more than on the replay
    simulator's smooth leg (docs/hardware.md): the patient's mid-segment accelerations are
    large (contact impacts)."""
    from controller.hw.emulators.imu import YostEmulator
    from controller.hw.estimation import Inclination

    g = PatientGait("right")
    imus = {s: YostEmulator(f"{s}_right", g, serial_number=1) for s in ("thigh", "shank")}
    filters = {s: Inclination() for s in imus}
    gyro_deg = {}
    for s, f in filters.items():
        gyro_deg[s] = g.segment(imus[s].seg, "right")[0]
        f.angle_deg, f.initialised = gyro_deg[s], True
    gyro_err, fused_err = {s: [] for s in imus}, {s: [] for s in imus}
    k = 0
    while not g.patient.fallen and k < 2000:
        g.step(0.0)
        k += 1
        for s, imu in imus.items():
            _, _, gz, ax, ay, _ = imu._sample(k * 1e-3)
            true = g.segment(imu.seg, "right")[0]
            gyro_deg[s] += math.degrees(gz) * 1e-3
            gyro_err[s].append(gyro_deg[s] - true)
            fused_err[s].append(filters[s].update(gz, ax, ay, 1e-3) - true)
    assert k > 300, "the patient fell before it walked"
    for s in imus:
        assert np.max(np.abs(gyro_err[s])) < 1.0, s                 # rates: the patient's, noise 0.002 rad/s
        assert np.median(np.abs(fused_err[s])) < 30.0, s            # measured 12-16 deg over 5 s


@pytest.mark.slow
def test_the_hardware_plant_reads_the_patient_on_real_ptys():
    """`AngelaaHardware` on real ptys under the real tick: the encoder reads the patient's knee,
    the knee moves, the patient's falls are in the board's truth; the frame has no body pose."""
    cfg = law.compile_config(ControllerConfig())
    plant, rig = emulated_plant(walk=True, start=True, realtime=True)
    try:
        with host_realtime():
            f = plant.read()
            st = law.TickState(cfg, f.knee_angle_deg)
            knees, pairs, t_next = [], [], time.monotonic()
            for k in range(3000):
                f = plant.read()
                st, cmd = law.step(st, f, cfg)
                plant.write(cmd)
                knees.append(f.knee_angle_deg)
                if k % 100 == 99:
                    pairs.append((f.knee_angle_deg, rig.query("board")["sim_knee_deg"]))
                t_next += 0.001
                d = t_next - time.monotonic()
                if d > 0:
                    time.sleep(d)
            truth = rig.query("board")
    finally:
        plant.stop()
        rig.stop()
    assert {"falls", "fallen", "sim_knee_deg"} <= set(truth) and truth["falls"] >= 0
    # the encoder reads the patient's knee, a few ms of pty and query latency apart
    assert np.median([abs(a - b) for a, b in pairs]) < 2.0, pairs
    assert np.ptp(knees) > 5.0
    assert f.contacts == -1 and math.isnan(f.trunk_angle_deg)    # hardware: no body pose in the frame
