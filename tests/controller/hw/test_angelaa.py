"""AngelaaHardware end to end against the emulated board and IMUs on real ptys.

Assertions are on counts, modes and sequences, never on timing jitter.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
import tty

import pytest

from controller.errors import PlantError
from controller.hw import kneeboard as kb
from controller.hw.angelaa import AngelaaHardware
from controller.hw.board_link import BoardLink
from controller.hw.emulators import EmulatorRig, emulated_profile
from controller.hw.testing import emulated_plant, measure_torque_step
from controller.law.frames import Command, DriveMode
from controller.sea import TorqueLoopPI, default_actuator, default_torque_loop

from ...support.realtime import host_realtime

ESTOP = 64  # controller.law.safety.Event.ESTOP


@pytest.fixture(autouse=True, scope="module")
def _host_priority():
    with host_realtime():
        yield


def run(plant, ticks, mode=DriveMode.PASSIVE_DAMPING, torque_nm=0.0, events=0, write=True):
    """Drive the plant for ``ticks`` ticks of about 1 ms; returns the frames' ages (knee, imu), ms."""
    cmd = Command()
    cmd.mode = mode
    cmd.knee_torque_nm = torque_nm
    cmd.events = events
    ages = []
    t_next = time.monotonic()
    for _ in range(ticks):
        f = plant.read()
        ages.append(((f.t_ns - f.knee_t_ns) / 1e6, (f.t_ns - f.imu_t_ns) / 1e6))
        if write:
            plant.write(cmd)
        t_next += 0.001
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    return ages


def wait_for(pred, plant, seconds, **kw):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        run(plant, 10, **kw)
        if pred():
            return True
    return False


@pytest.fixture
def locked():
    plant, rig = emulated_plant(walk=False, knee_locked_deg=20.0, start=True, realtime=True)
    yield plant, rig
    plant.stop()
    rig.stop()


@pytest.fixture
def walking():
    # the walking simulator's leg (a known 1.52 s stride) rather than the default virtual patient
    plant, rig = emulated_plant(walk=True, start=True, realtime=True, physics="walking")
    yield plant, rig
    plant.stop()
    rig.stop()


# --- the torque loop alone -----------------------------------------------------------------

def test_pi_output_limit_and_anti_windup():
    act = default_actuator()
    pi = TorqueLoopPI(default_torque_loop().model_copy(update={"feedforward": 0.0, "kd_a_s_nm": 0.0}), act)
    for _ in range(5000):  # 5 s of a demand the actuator cannot reach
        out = pi.update(1000.0, 0.0, 1e-3)
    assert out == act.current_limit_a and pi.saturated
    assert pi.integral_a <= act.current_limit_a
    # the error reverses: the output leaves saturation at once, not after unwinding 5 s
    out = pi.update(0.0, 50.0, 1e-3)
    assert out < act.current_limit_a
    assert pi.update(-1000.0, 0.0, 1e-3) == -act.current_limit_a


def test_pi_non_finite_is_safe():
    pi = TorqueLoopPI(default_torque_loop(), default_actuator())
    pi.update(10.0, 0.0, 1e-3)
    assert pi.update(math.nan, 0.0, 1e-3) == 0.0
    assert pi.integral_a == 0.0


# --- reads ------------------------------------------------------------------------------------

def test_reads_match_the_emulated_truth(locked):
    plant, rig = locked
    run(plant, 100)
    f = plant.read()
    truth = rig.query("board")
    assert f.knee_angle_deg == pytest.approx(truth["knee_deg"], abs=3 * 360 / 2**17)
    assert abs(f.knee_torque_nm - truth["true_torque_nm"]) < 0.5
    for name in ("thigh_angle_deg", "sound_thigh_angle_deg", "sound_shank_angle_deg"):
        assert getattr(f, name) == pytest.approx(90.0, abs=2.0)  # standing: vertical
    assert f.knee_t_ns > 0 and f.imu_t_ns > 0
    st = plant.stats()
    assert st["board_corrupt"] == 0 and st["board_seq_gaps"] == 0
    assert all(s["health"] == "ok" for s in st["imus"].values())


def test_t_ns_advances_and_counts(locked):
    plant, _ = locked
    before = plant.stats()["samples"]
    last = 0
    for _ in range(50):
        f = plant.read()
        assert f.t_ns > last
        last = f.t_ns
        plant.write(Command())
        time.sleep(0.001)
    assert plant.stats()["samples"] - before >= 25


def test_calibration_offset_and_direction(tmp_path):
    profile = emulated_profile(tmp_path, knee_offset_counts=130000, knee_direction=-1,
                               spring_offset_deg=2.0)
    rig = EmulatorRig(profile, walk=False, knee_locked_deg=35.0, realtime=True).start()
    plant = AngelaaHardware(profile)
    try:
        plant.start()
        run(plant, 50)
        f = plant.read()
        assert f.knee_angle_deg == pytest.approx(35.0, abs=0.01)  # offset wraps past 2**17
        assert abs(f.knee_torque_nm) < 0.5  # spring offset removed
    finally:
        plant.stop()
        rig.stop()


# --- staleness, faults, reconnect -------------------------------------------------------------

def test_stalled_board_reads_stale_then_recovers(locked):
    plant, rig = locked
    run(plant, 50)
    rig.inject("board", "stall", duration_s=1.0)
    run(plant, 20)
    n0 = plant.stats()["samples"]
    ages = run(plant, 200)
    assert plant.stats()["samples"] == n0  # nothing accepted while the board is silent
    assert max(a[0] for a in ages) > 100.0  # knee_t_ns ages: the safety layer's knee_stale_s sees it
    assert wait_for(lambda: plant.stats()["samples"] > n0 + 100, plant, 10.0)  # fresh again


def test_corrupt_board_frames_dropped_and_counted(locked):
    plant, rig = locked
    run(plant, 30)
    s0 = plant.stats()
    sent = lambda: rig.query("board")["pending_faults"] == 0  # noqa: E731
    for kind, count in (("bad_checksum", 7), ("wrong_length", 4), ("drop", 5), ("garbage", 300)):
        rig.inject("board", kind, count=count)
        assert wait_for(sent, plant, 10.0)  # one fault at a time, even if the emulator lags
    # sent is not yet read: the host's reader may lag on a busy machine
    assert wait_for(lambda: plant.stats()["board_bad_length"] - s0["board_bad_length"] >= 4
                    and plant.stats()["board_corrupt"] - s0["board_corrupt"] >= 12, plant, 10.0)
    run(plant, 20)
    s1 = plant.stats()
    # a flipped byte fails the CRC, or the COBS structure if it hit a code byte
    assert (s1["board_bad_crc"] + s1["board_bad_cobs"]) - (s0["board_bad_crc"] + s0["board_bad_cobs"]) >= 7
    assert s1["board_bad_length"] - s0["board_bad_length"] == 4
    assert s1["board_seq_gaps"] - s0["board_seq_gaps"] >= 3  # crc burst, length burst, drop
    assert s1["board_corrupt"] - s0["board_corrupt"] >= 12
    assert wait_for(lambda: plant.stats()["samples"] - s1["samples"] >= 50, plant, 10.0)  # the stream goes on


def test_stuck_board_values_go_stale(locked):
    plant, rig = locked
    run(plant, 30)
    rig.inject("board", "stuck", duration_s=0.3)
    ages = run(plant, 150)
    assert max(a[0] for a in ages) > 3.0
    assert plant.stats()["frozen_samples"] > 0


def test_stalled_imu_goes_stale_and_is_reconfigured(walking):
    plant, rig = walking
    run(plant, 50)
    rig.inject("thigh_left", "stall", duration_s=0.6)  # beyond imu_dead_s = 0.25 s
    ages = run(plant, 150)
    assert max(a[1] for a in ages) > 50.0  # imu_t_ns: the oldest of the four needed IMUs
    # dead, down while reconfiguring, then ok: judged by the reconnect it leaves behind, since a
    # busy machine may let the whole passage happen between two looks
    imu = lambda: plant.stats()["imus"]["thigh_left"]  # noqa: E731
    assert wait_for(lambda: imu()["reconnects"] >= 1, plant, 10.0)
    assert wait_for(lambda: imu()["health"] == "ok", plant, 10.0)
    p0 = plant.stats()["imus"]["thigh_left"]["packets"]
    run(plant, 100)
    assert plant.stats()["imus"]["thigh_left"]["packets"] - p0 >= 50  # streaming again


def test_unplugged_board_is_reconnected_and_needs_an_estop_reset(locked):
    plant, rig = locked
    run(plant, 50, mode=DriveMode.TORQUE, torque_nm=5.0)
    rig.inject("board", "unplug", duration_s=0.3)
    run(plant, 100, mode=DriveMode.TORQUE, torque_nm=5.0)  # no exception escapes
    f = plant.read()
    assert f.board_estop and not plant.stats()["board_connected"]
    assert wait_for(lambda: plant.stats()["board_reconnects"] == 1, plant, 10.0,
                    mode=DriveMode.TORQUE, torque_nm=5.0)
    run(plant, 50, mode=DriveMode.TORQUE, torque_nm=5.0)
    assert plant.read().board_estop  # still asks for an e-stop reset
    assert rig.query("board")["mode"] == 1  # and the drive stays in passive damping
    run(plant, 20, mode=DriveMode.PASSIVE_DAMPING, events=ESTOP)  # the safety layer latched
    run(plant, 50, mode=DriveMode.TORQUE, torque_nm=5.0)  # the operator reset it: ARM, then torque
    assert not plant.read().board_estop
    assert rig.query("board")["mode"] == 2


def test_unplugged_imu_is_reconnected(walking):
    plant, rig = walking
    run(plant, 30)
    rig.inject("foot_right", "unplug", duration_s=0.2)
    run(plant, 100)
    assert plant.stats()["imus"]["foot_right"]["io_errors"] == 1
    assert wait_for(lambda: plant.stats()["imus"]["foot_right"]["health"] == "ok", plant, 10.0)


# --- the board side -------------------------------------------------------------------------

def test_board_watchdog_goes_to_passive_damping(locked):
    plant, rig = locked
    run(plant, 100, mode=DriveMode.TORQUE, torque_nm=10.0)
    assert rig.query("board")["mode"] == 2
    trips = rig.query("board")["watchdog_trips"]
    run(plant, 40, write=False)  # the host stops commanding for 40 ms
    st = rig.query("board")
    assert st["mode"] == 1 and st["tripped"] and st["watchdog_trips"] == trips + 1
    assert plant.stats()["board_status"] & kb.Status.WATCHDOG_TRIPPED
    assert plant.stats()["board_mode"] == 1  # the host sees it in the SAMPLE status
    # host acknowledges, then torque again
    assert wait_for(lambda: rig.query("board")["mode"] == 2, plant, 2.0, mode=DriveMode.TORQUE,
                    torque_nm=10.0)
    assert plant.stats()["watchdog_trips_seen"] >= 1


def test_estop_reaches_the_board_and_rearms(locked):
    plant, rig = locked
    run(plant, 50, mode=DriveMode.TORQUE, torque_nm=10.0)
    run(plant, 20, mode=DriveMode.PASSIVE_DAMPING, events=ESTOP)
    st = rig.query("board")
    assert st["estop_latched"] and st["mode"] == 1
    run(plant, 100, mode=DriveMode.TORQUE, torque_nm=10.0)  # e-stop reset: ARM is sent
    assert not rig.query("board")["estop_latched"]
    assert rig.query("board")["mode"] == 2
    assert plant.stats()["estops_sent"] >= 1 and plant.stats()["arms_sent"] >= 1


def test_hardware_estop_input_reported(locked):
    plant, rig = locked
    rig.set("board", "hw_estop", True)
    run(plant, 20, mode=DriveMode.TORQUE, torque_nm=10.0)
    assert plant.read().board_estop
    assert rig.query("board")["mode"] == 1


# --- the torque loop closed through the emulated SEA ----------------------------------------

def test_torque_step_tracked(locked):
    plant, rig = locked
    # this tests the torque loop, not the watchdog: a host pause > 10 ms on a busy machine
    # would trip it and void the try, so the emulated board gets a 200 ms watchdog here
    rig.set("board", "watchdog_us", 200_000)
    for _ in range(3):
        r = measure_torque_step(plant, step_nm=20.0, hold_s=0.6)
        if r["watchdog_trips"] == 0:
            break
    assert r["watchdog_trips"] == 0
    assert abs(r["steady_error_nm"]) < 1.0  # median of the last 300 ms
    assert r["overshoot"] < 0.3
    assert 0 < r["rise_ticks"] < 200  # about 40 on a quiet machine
    truth = rig.query("board")
    assert truth["true_torque_nm"] == pytest.approx(20.0, abs=1.5)
    assert plant.stats()["board_corrupt"] == 0


def test_gait_events_while_walking(walking):
    plant, _ = walking
    hs = to = 0
    seq = []
    cmd = Command()
    t_next = time.monotonic()
    # 5 s on the walking simulator's 1.52 s stride (the first event is a heel strike after a
    # mid-swing peak, ~1.5 s in): three heel strikes and two toe-offs
    for _ in range(5000):
        f = plant.read()
        if f.heel_strike:
            hs += 1
            seq.append("HS")
        if f.toe_off:
            to += 1
            seq.append("TO")
        plant.write(cmd)
        t_next += 0.001
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    assert 2 <= hs <= 4 and 2 <= to <= 4
    assert all(a != b for a, b in itertools.pairwise(seq))  # they alternate


def test_static_tare_through_the_plant(locked):
    plant, _ = locked
    run(plant, 50)
    plant.begin_tare()
    run(plant, 300)
    out = plant.finish_tare()
    assert set(out) == {"thigh_left", "shank_left", "thigh_right", "shank_right"}  # feet not tared
    assert all(v["samples"] >= 100 for v in out.values())
    run(plant, 50)
    f = plant.read()
    for name in ("thigh_angle_deg", "sound_thigh_angle_deg", "sound_shank_angle_deg"):
        assert getattr(f, name) == pytest.approx(90.0, abs=0.5)


def test_jittery_board_is_late_not_corrupt(locked):
    plant, rig = locked
    run(plant, 30)
    s0 = plant.stats()
    rig.inject("board", "jitter", count=6, duration_s=0.3)  # up to 6 ms late
    ages = run(plant, 300)
    s1 = plant.stats()
    assert max(a[0] for a in ages) > 3.0  # late bytes: old samples, seen by the safety layer
    assert s1["board_corrupt"] == s0["board_corrupt"] and s1["board_seq_gaps"] == s0["board_seq_gaps"]
    assert s1["samples"] - s0["samples"] >= 150  # late, none lost


def test_plant_withholds_torque_on_stale_samples(locked):
    plant, rig = locked
    run(plant, 50, mode=DriveMode.TORQUE, torque_nm=10.0)
    w0 = plant.stats()["torque_withheld"]
    rig.inject("board", "drop", count=40)  # the board listens, its SAMPLEs are lost
    run(plant, 60, mode=DriveMode.TORQUE, torque_nm=10.0)  # no safety layer in this loop
    assert plant.stats()["torque_withheld"] - w0 >= 20  # passive damping after torque_hold_s
    assert wait_for(lambda: rig.query("board")["mode"] == 2, plant, 2.0, mode=DriveMode.TORQUE,
                    torque_nm=10.0)  # and torque again with fresh samples



def _board_answering_request(n: int, fds: list):
    """A pty whose far end answers only the n-th HELLO_REQUEST; (port, times of the requests seen)."""
    ctl, sub = os.openpty()
    fds += (ctl, sub)
    tty.setraw(sub)
    seen = []

    def serve():
        dec = kb.FrameDecoder()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(seen) < n:
            try:
                dec.feed(os.read(ctl, 256))
            except OSError:
                return
            while (fr := dec.next()) is not None:
                if fr[0] == kb.MsgType.HELLO_REQUEST:
                    seen.append(time.monotonic())
                    if len(seen) == n:
                        os.write(ctl, kb.encode_frame(kb.MsgType.HELLO, 0, 0, 0x0100, 14,
                                                      kb.PROTOCOL_VERSION, 1, 0))

    threading.Thread(target=serve, daemon=True).start()
    return os.ttyname(sub), seen


def test_handshake_asks_again_when_a_request_goes_unanswered():
    fds: list[int] = []
    try:
        port, seen = _board_answering_request(3, fds)
        hello = BoardLink(port, 115200).open_and_handshake(timeout_s=2.0, resend_s=0.1)
        assert hello[1] == 14 and len(seen) == 3          # the third request answered
        assert seen[2] - seen[0] > 0.15                    # asked again at its pace, not flooded
        port, seen = _board_answering_request(99, fds)     # a board that never answers
        b = BoardLink(port, 115200)
        t0 = time.monotonic()
        with pytest.raises(PlantError, match=r"did not answer HELLO_REQUEST within 0\.5 s"):
            b.open_and_handshake(timeout_s=0.5, resend_s=0.1)
        assert time.monotonic() - t0 >= 0.5 and len(seen) >= 3 and b.fd < 0
    finally:
        for fd in fds:
            os.close(fd)
