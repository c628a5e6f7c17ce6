"""The emulated ANGELAA devices on the older walking simulator's physics (``physics="walking"``).

The emulators' default physics is the virtual patient (`controller.hw.emulators.PatientGait`,
tested in tests/controller/hw/test_patient_physics.py); this file keeps the `SimGait` option honest.
`AngelaaHardware` on the emulators (real ptys, the rig in its own process) under
`controller.law.step`: the knee the controller sees is the walking simulator's knee driven by
the series-elastic actuator's torque. Three things a replay of recorded gait cannot produce:

- the stride is the simulator's (1.52 s at 0.75 m/s, from the heel strikes the controller
  detects on the foot IMU), not Winter's recorded 0.987 s;
- in torque mode the swing peak is that of a `WalkingSim` driven by the same law and gains
  (47 deg with Table I), within the SEA's torque tracking and one tick of delay;
- after an e-stop the board's passive damping (shorted motor behind the spring) holds the
  swing far lower, as the same actuator and leg give without any host (computed here, in
  process, from the emulator's own SEA model and `WalkingSim`).
"""

from __future__ import annotations

import statistics
import time
from itertools import pairwise

import pytest

from controller import law
from controller.hw.emulators import emulated_profile
from controller.hw.emulators.rig import build_devices
from controller.hw.testing import emulated_plant
from controller.law import safety
from controller.law.params import ControllerConfig
from controller.sim.walking import WalkingSim

from ...support.realtime import host_realtime

TICKS = 5000  # per phase: three heel strikes at a 1.52 s stride


def _run(plant, cfg, st, ticks):
    """Sleep-paced 1 kHz loop; knee angles and the ticks with a heel strike."""
    knees, hs, hs_t = [], [], []
    t_next = time.monotonic()
    for k in range(ticks):
        f = plant.read()
        if f.heel_strike:
            hs.append(k)
            hs_t.append(f.t_ns * 1e-9)
        st, cmd = law.step(st, f, cfg)
        plant.write(cmd)
        knees.append(f.knee_angle_deg)
        t_next += 0.001
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    return st, knees, hs, hs_t


def _stride_peaks(knees, hs):
    """Largest knee flexion of each complete stride (heel strike to heel strike)."""
    return [max(knees[a:b]) for a, b in pairwise(hs) if b - a > 500]


def _sim_peaks(cfg, ticks=4600):
    sim = WalkingSim()
    sim.start()
    f = sim.read()
    st = law.TickState(cfg, f.knee_angle_deg)
    knees, hs = [], []
    for k in range(ticks):
        f = sim.read()
        if f.heel_strike:
            hs.append(k)
        st, cmd = law.step(st, f, cfg)
        sim.write(cmd)
        knees.append(f.knee_angle_deg)
    return sim.stride_s, _stride_peaks(knees, [0, *hs])


def _passive_peaks(ticks=4600):
    """The emulator's own board (passive damping: it starts with its watchdog tripped) on the
    simulated leg, stepped here without ptys or host."""
    devs = build_devices(emulated_profile("/nonexistent"), True, None, "walking")
    board = devs["board"]
    board.boot(0.0)
    knees, hs, last = [], [0], None
    for k in range(1, ticks + 1):
        board.tick(k * 1e-3)
        assert board.effective_mode() == 1
        knees.append(board.knee_deg)
        t = board.gait.truth()["stride_t_s"]
        if last is not None and t < last:
            hs.append(k - 1)
        last = t
    return _stride_peaks(knees, hs)


@pytest.fixture(scope="module")
def runs():
    cfg = law.compile_config(ControllerConfig())
    plant, rig = emulated_plant(walk=True, start=True, realtime=True, physics="walking")
    try:
        with host_realtime():
            f = plant.read()
            st = law.TickState(cfg, f.knee_angle_deg)
            st, k_torque, hs_torque, t_torque = _run(plant, cfg, st, TICKS)
            truth = rig.query("board")
            safety.latch_estop(st.safety)
            st, k_estop, hs_estop, t_estop = _run(plant, cfg, st, TICKS)
            board_mode = rig.query("board")["mode"]
    finally:
        plant.stop()
        rig.stop()
    return {"cfg": cfg, "torque": (k_torque, hs_torque), "estop": (k_estop, hs_estop),
            "hs_t": t_torque + t_estop, "truth": truth, "board_mode": board_mode}


def test_the_stride_is_the_simulators(runs):
    stride_s, _ = _sim_peaks(runs["cfg"], 10)
    hs_t = runs["hs_t"]                          # host clock at each detected heel strike
    periods = [b - a for a, b in pairwise(hs_t) if b - a > 0.5]
    assert len(periods) >= 4, hs_t
    # Winter's recorded stride (a replay) is 0.987 s; a detection may move by a few samples
    assert statistics.median(periods) == pytest.approx(stride_s, abs=0.03)
    assert runs["truth"]["stride_s"] == pytest.approx(stride_s)


def test_torque_mode_knee_follows_the_walking_simulator_under_the_same_law(runs):
    _, sim_peaks = _sim_peaks(runs["cfg"])
    peaks = _stride_peaks(*runs["torque"])
    assert len(peaks) >= 2 and len(sim_peaks) >= 2
    # the SEA tracks the law's torque within a few Nm, one tick late (later when a busy machine
    # stalls the host, and the board's watchdog may then damp a stride): the swing peak stays
    # closer to the simulator's than to the 12 deg higher unpowered swing of a free knee
    # (59.6 deg) or Winter's replay (60.5 deg)
    got, want = statistics.median(peaks), statistics.median(sim_peaks)
    assert got == pytest.approx(want, abs=6.0), (
        f"swing peak {got:.1f} deg against the simulator's {want:.1f}; per stride {peaks}; "
        f"board watchdog trips {runs['truth'].get('watchdog_trips')}")


def test_estop_passive_damping_changes_the_knee_motion(runs):
    assert runs["board_mode"] == 1  # the e-stop reached the board: passive damping
    peaks = _stride_peaks(*runs["estop"])
    torque = statistics.median(_stride_peaks(*runs["torque"]))
    assert len(peaks) >= 2
    # a replay moves the knee the same whatever the drive does; the simulated leg does not
    assert torque - statistics.median(peaks) > 10.0
    assert statistics.median(peaks) == pytest.approx(statistics.median(_passive_peaks()), abs=2.0)
