"""Fault injection through the whole tick: emulated devices -> AngelaaHardware -> law.step.

Each fault gives its documented safe behaviour and an alarm (`Command.events`), a counter in
`AngelaaHardware.stats()`, and no exception escapes the loop.
"""

from __future__ import annotations

import time

import pytest

from controller import law
from controller.hw.testing import emulated_plant
from controller.law.frames import DriveMode
from controller.law.params import ControllerConfig
from controller.law.safety import Event, reset_estop

from ...support.realtime import host_realtime


@pytest.fixture(autouse=True, scope="module")
def _host_priority():
    with host_realtime():
        yield


class Loop:
    """A sleep-paced 1 kHz read -> step -> write loop that records events and modes.

    `run` returns the OR of all events and the per-tick modes; ``self.ticks_with`` counts
    the ticks that raised each event. On a shared VM a tick or the emulator may pause for
    milliseconds, so "clean" is judged on the share of ticks, never on a single tick.
    """

    def __init__(self, plant):
        self.plant = plant
        self.cfg = law.compile_config(ControllerConfig())
        f = plant.read()
        self.st = law.TickState(self.cfg, knee_angle_deg=f.knee_angle_deg)

    def run(self, ticks):
        events = 0
        modes = []
        self.ticks_with = {}
        t_next = time.monotonic()
        for _ in range(ticks):
            f = self.plant.read()
            self.st, cmd = law.step(self.st, f, self.cfg)
            self.plant.write(cmd)
            events |= cmd.events
            for e in (Event.KNEE_STALE, Event.IMU_STALE, Event.ESTOP):
                if cmd.events & e:
                    self.ticks_with[e] = self.ticks_with.get(e, 0) + 1
            modes.append(int(cmd.mode))
            t_next += 0.001
            d = t_next - time.monotonic()
            if d > 0:
                time.sleep(d)
        return events, modes


@pytest.fixture(scope="module")
def setup():
    plant, rig = emulated_plant(walk=True, start=True, realtime=True)
    loop = Loop(plant)
    loop.run(300)
    yield plant, rig, loop
    plant.stop()
    rig.stop()


def test_walks_clean(setup):
    plant, rig, loop = setup
    s0 = plant.stats()
    events, modes = loop.run(500)
    s1 = plant.stats()
    assert not events & (Event.ESTOP | Event.BOARD_ESTOP)
    assert s1["board_corrupt"] == s0["board_corrupt"] and s1["board_seq_gaps"] == s0["board_seq_gaps"]
    assert s1["samples"] - s0["samples"] >= 250  # a starved emulator skips samples, never garbles
    # KNEE_STALE may flag a tick where the VM paused the emulators: judged by share only
    assert modes.count(int(DriveMode.TORQUE)) > 250
    modes_seen = set()
    for _ in range(5):  # the board's mode, sampled: a VM pause may make one tick passive
        loop.run(10)
        modes_seen.add(rig.query("board")["mode"])
    assert int(DriveMode.TORQUE) in modes_seen


#: Length of an injected stall, s: far beyond the ticks looked at inside it (0.2 s), so that a busy
#: machine pausing this process for a few hundred ms still looks inside it.
STALL_S = 1.5


def _run_until(loop, t_end):
    while time.monotonic() < t_end:
        loop.run(50)


def test_board_stall_safe_damping(setup):
    _, rig, loop = setup
    t0 = time.monotonic()
    rig.inject("board", "stall", duration_s=STALL_S)
    loop.run(20)
    _, modes = loop.run(200)  # inside the stall
    assert loop.ticks_with.get(Event.KNEE_STALE, 0) == 200  # every tick: 5 ms staleness limit
    assert modes.count(int(DriveMode.PASSIVE_DAMPING)) == 200
    _run_until(loop, t0 + STALL_S + 0.6)
    _, modes = loop.run(200)
    assert modes.count(int(DriveMode.TORQUE)) >= 100  # back once samples are fresh


def test_corrupt_frames_counted_not_alarmed(setup):
    plant, rig, loop = setup
    c0 = plant.stats()["board_corrupt"]
    rig.inject("board", "bad_checksum", count=3)
    n0 = plant.stats()["samples"]
    events, _ = loop.run(100)
    assert plant.stats()["board_corrupt"] - c0 == 3  # each one dropped and counted
    assert plant.stats()["samples"] - n0 >= 50  # the stream goes on
    assert not events & (Event.ESTOP | Event.BOARD_ESTOP)


def test_imu_stall_drops_imu_features_keeps_impedance(setup):
    plant, rig, loop = setup
    rig.inject("shank_left", "stall", duration_s=STALL_S)
    loop.run(40)
    _, modes = loop.run(150)  # inside the stall
    assert loop.ticks_with.get(Event.IMU_STALE, 0) == 150  # 20 ms staleness limit
    # impedance control continues: a tick leaves TORQUE only for a (VM-pause) stale knee
    passive = len(modes) - modes.count(int(DriveMode.TORQUE))
    assert passive <= loop.ticks_with.get(Event.KNEE_STALE, 0)
    health = lambda: plant.stats()["imus"]["shank_left"]["health"]  # noqa: E731
    deadline = time.monotonic() + 20
    while health() == "ok" and time.monotonic() < deadline:
        loop.run(20)  # dead after 250 ms without a packet
    while health() != "ok" and time.monotonic() < deadline:
        loop.run(20)  # reconfigured once it answers again
    assert health() == "ok"
    p0 = plant.stats()["imus"]["shank_left"]["packets"]
    loop.run(100)
    assert plant.stats()["imus"]["shank_left"]["packets"] - p0 >= 50  # streaming again


def test_board_unplug_estops_until_reset(setup):
    plant, rig, loop = setup
    rig.inject("board", "unplug", duration_s=0.2)
    events, modes = loop.run(200)
    assert events & Event.BOARD_ESTOP and events & Event.ESTOP
    deadline = time.monotonic() + 20
    while plant.stats()["board_reconnects"] < 1 and time.monotonic() < deadline:
        loop.run(50)
    assert plant.stats()["board_reconnects"] == 1
    events, modes = loop.run(100)
    assert events & Event.ESTOP and modes[-1] == int(DriveMode.PASSIVE_DAMPING)  # latched
    assert rig.query("board")["mode"] == int(DriveMode.PASSIVE_DAMPING)
    reset_estop(loop.st.safety)  # the operator
    loop.run(200)
    deadline = time.monotonic() + 20   # a busy machine's pauses make single ticks stale: judged by share
    events, modes = loop.run(50)
    while modes.count(int(DriveMode.TORQUE)) < 45 and time.monotonic() < deadline:
        events, modes = loop.run(50)
    assert not events & Event.ESTOP and modes.count(int(DriveMode.TORQUE)) >= 45
    assert rig.query("board")["commanded_mode"] == int(DriveMode.TORQUE)
