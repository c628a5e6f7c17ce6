"""Telemetry ring and command mailbox across real processes and real shared memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from controller.law.params import GainSchedule
from controller.runtime.ipc import (
    _REP_OFF,
    _REQ_OFF,
    FIELD_NAMES,
    Flag,
    H,
    IpcError,
    Lifecycle,
    MailboxClient,
    RingReader,
    RingWriter,
    Segment,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))

# Every field of record n is a function of n, so a torn record (half old, half new) shows.
WRITER = r"""
import sys
from controller.law.frames import Command, SensorFrame
from controller.runtime.ipc import RingWriter, Segment

seg = Segment.attach(sys.argv[1])
w = RingWriter(seg)
f, c = SensorFrame(), Command()
for n in range(int(sys.argv[2])):
    x = float(n)
    f.t_ns = 3 * n
    f.knee_angle_deg = x; f.knee_velocity_deg_s = x + 1; f.reference_knee_velocity_deg_s = x + 2
    f.knee_torque_nm = x + 3; f.thigh_angle_deg = x + 4; f.sound_thigh_angle_deg = x + 5
    f.sound_shank_angle_deg = x + 6; f.sound_thigh_velocity_deg_s = x + 7
    f.sound_shank_velocity_deg_s = x + 8
    c.gait_state = n % 4 + 1; c.mode = n % 3; c.events = n & 0xFFF
    c.reference_knee_angle_deg = x + 9; c.tau_impedance_nm = x + 10; c.tau_adaptive_nm = x + 11
    c.knee_torque_nm = x + 12
    w.publish(n, f, c, n & 15, n + 1, n + 2, n + 3, n + 4, n + 5, n + 6)
"""


def _check_records(rec: np.ndarray) -> None:
    n = rec["tick"]
    x = n.astype(float)
    assert (rec["t_ns"] == 3 * n).all()
    offsets = {"knee_angle_deg": 0, "knee_velocity_deg_s": 1, "reference_knee_velocity_deg_s": 2,
               "knee_torque_measured_nm": 3, "thigh_angle_deg": 4, "sound_thigh_angle_deg": 5,
               "sound_shank_angle_deg": 6, "sound_thigh_velocity_deg_s": 7,
               "sound_shank_velocity_deg_s": 8, "reference_knee_angle_deg": 9, "tau_impedance_nm": 10,
               "tau_adaptive_nm": 11, "knee_torque_nm": 12}
    for name, k in offsets.items():
        assert (rec[name] == x + k).all(), name
    assert (rec["gait_state"] == n % 4 + 1).all()
    assert (rec["mode"] == n % 3).all()
    assert (rec["safety_events"] == n & 0xFFF).all()
    assert (rec["flags"] == n & 15).all()
    for name, k in (("schedule_version", 1), ("trial_id", 2), ("lateness_ns", 3), ("period_ns", 4),
                    ("compute_ns", 5), ("overruns", 6)):
        assert (rec[name] == n + k).all(), name


@pytest.fixture
def segment():
    seg = Segment.create(64)
    yield seg
    seg.close()
    seg.unlink()


def _env():
    return {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_layout_defined_once():
    assert FIELD_NAMES[0] == "tick" and len(set(FIELD_NAMES)) == len(FIELD_NAMES)


def test_two_processes_hammering_reader_sees_no_torn_record(segment):
    """A writer process fills a 64-slot ring as fast as it can; every record read is whole."""
    total = 200_000
    proc = subprocess.Popen([sys.executable, "-c", WRITER, segment.name, str(total)], env=_env())
    reader = RingReader(segment, start="oldest")
    got = lost = batches = 0
    last_tick = -1
    try:
        while True:
            done = proc.poll() is not None
            b = reader.read_new()
            if b.records.size:
                _check_records(b.records)
                ticks = b.records["tick"]
                assert ticks[0] > last_tick and (np.diff(ticks) > 0).all()
                got += ticks.size
                last_tick = int(ticks[-1])
            lost += b.lost
            batches += 1
            if done and reader.cursor >= reader.write_count():
                break
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == 0
    assert got > 0 and last_tick == total - 1
    # every record is either received or counted as lost: nothing vanishes silently
    assert got + lost == total
    assert batches > 10


def test_late_attach_and_reader_overrun(segment):
    """A reader attached late starts at the newest (or oldest kept) record; falling behind is reported."""
    from controller.law.frames import Command, SensorFrame

    w = RingWriter(segment)
    f, c = SensorFrame(), Command()

    def write(k):
        for _ in range(k):
            n = w.count
            f.t_ns = 3 * n
            w.publish(n, f, c, 0, 1, 0, 0, 0, 0, 0)

    write(1000)
    oldest = RingReader(segment, start="oldest")
    latest = RingReader(segment)
    b = oldest.read_new()
    assert b.lost == 0
    assert b.records["tick"][-1] == 999 and b.records.size == 64 - RingReader.GUARD
    assert latest.read_new().records.size == 0
    write(10)
    b = latest.read_new()
    assert list(b.records["tick"]) == list(range(1000, 1010)) and b.lost == 0
    write(500)  # more than the ring holds: the reader has fallen behind
    b = latest.read_new()
    assert b.lost == 500 - (64 - RingReader.GUARD)
    assert b.records["tick"][-1] == 1509
    assert latest.lost_total == b.lost
    assert list(RingReader(segment).latest(5)["tick"]) == [1505, 1506, 1507, 1508, 1509]


def test_the_header_says_since_when_the_gait_state_lasts_and_the_knee_range_in_it(segment):
    """A dashboard opened while a state lasts reads its start and the knee's extremes, not only what it saw."""
    from controller.law.frames import Command, SensorFrame

    w, r = RingWriter(segment), RingReader(segment)
    f, c = SensorFrame(), Command()
    for n, (state, knee) in enumerate([(1, 5.0), (1, 9.0), (3, 20.0), (3, float("nan")), (3, 61.5), (3, float("inf")),
                                       (3, 40.25)]):
        c.gait_state, f.knee_angle_deg = state, knee
        w.publish(n, f, c, 0, 1, 0, 0, 0, 0, 0)
    got = r.counters()
    assert (got["gait_since_tick"], got["gait_peak_deg"], got["gait_low_deg"]) == (2, 61.5, 20.0)
    c.gait_state, f.knee_angle_deg = 4, float("nan")     # a new state without a finite angle yet
    w.publish(7, f, c, 0, 1, 0, 0, 0, 0, 0)
    got = r.counters()
    assert (got["gait_since_tick"], got["gait_peak_deg"], got["gait_low_deg"]) == (7, None, None)


def test_attach_refuses_foreign_or_missing_segment(tmp_path):
    with pytest.raises(IpcError, match="kneetune serve"):
        Segment.attach("kneetune-does-not-exist")
    name = f"kneetune-test-foreign-{os.getpid()}"
    with open(f"/dev/shm/{name}", "wb") as fh:
        fh.write(b"\0" * (1 << 20))
    try:
        with pytest.raises(IpcError, match="layout"):
            Segment.attach(name)
    finally:
        os.unlink(f"/dev/shm/{name}")


# -- mailbox against a real controller process --------------------------------------------------

@pytest.fixture(scope="module")
def controller():
    seg = Segment.create(4096)
    proc = subprocess.Popen([sys.executable, "-m", "controller.runtime.process", "--shm", seg.name, "--no-rt"],
                            env=_env())
    deadline = time.monotonic() + 60
    while seg.state() != Lifecycle.RUNNING:
        assert proc.poll() is None and time.monotonic() < deadline, seg.error()
        time.sleep(0.05)
    yield seg, MailboxClient(seg), RingReader(seg)
    proc.terminate()
    assert proc.wait(timeout=10) == 0
    assert seg.state() == Lifecycle.STOPPED
    seg.close()
    seg.unlink()


def _latest(reader: RingReader) -> np.void:
    time.sleep(0.02)
    return reader.latest(1)[0]


def test_mailbox_round_trip(controller):
    _seg, mb, reader = controller
    before = reader.config()
    version = before["config"]["schedule"]["version"]

    r = mb.send({"op": "set_humrac", "enabled": True})
    assert r.accepted and r.detail["humrac_enabled"] is True
    assert _latest(reader)["flags"] & Flag.HUMRAC
    assert reader.config()["config"]["humrac_enabled"] is True

    new = GainSchedule.model_validate(before["config"]["schedule"]).model_dump()
    new["version"] = version + 1
    new["state1"]["K"] = 2.5
    r = mb.send({"op": "set_schedule", "schedule": new})
    assert r.accepted, r.reason
    assert r.detail["version"] == version + 1
    assert _latest(reader)["schedule_version"] == version + 1
    assert reader.config()["config"]["schedule"]["state1"]["K"] == 2.5

    r = mb.send({"op": "set_impedance", "model": "viscimp", "expected_version": version + 1})
    assert r.accepted and r.detail["version"] == version + 2
    assert not _latest(reader)["flags"] & Flag.NEURIMP

    assert mb.send({"op": "trial_start", "trial_id": 7, "label": "baseline"}).accepted
    assert _latest(reader)["trial_id"] == 7
    assert not mb.send({"op": "trial_start", "trial_id": 8}).accepted
    assert mb.send({"op": "trial_stop", "trial_id": 7}).accepted
    assert _latest(reader)["trial_id"] == 0

    assert mb.send({"op": "estop"}).accepted
    rec = _latest(reader)
    assert rec["flags"] & Flag.ESTOP and rec["knee_torque_nm"] == 0.0
    assert reader.config()["estop"] is True
    assert mb.send({"op": "reset_estop"}).accepted
    assert not _latest(reader)["flags"] & Flag.ESTOP
    assert mb.send({"op": "set_humrac", "enabled": False}).accepted


@pytest.mark.parametrize("command, reason", [
    ({"op": "set_schedule", "schedule": {"state1": {"K": 99}}}, "state1.K"),
    ({"op": "set_schedule", "schedule": {"version": 1}}, "not the next one"),
    ({"op": "set_impedance", "model": "viscimp", "expected_version": 12345}, "reload"),
    ({"op": "set_impedance", "model": "springy"}, "impedance"),
    ({"op": "set_humrac", "enabled": "yes"}, "true or false"),
    ({"op": "trial_stop"}, "no trial"),
    ({"op": "launch"}, "unknown command"),
])
def test_refused_command_leaves_the_controller_unchanged(controller, command, reason):
    _seg, mb, reader = controller
    before_cfg = reader.config()
    before_rec = _latest(reader)
    r = mb.send(command)
    assert not r.accepted
    assert reason in r.reason
    assert reader.config() == before_cfg
    after = _latest(reader)
    assert after["tick"] > before_rec["tick"]          # still running
    for name in ("schedule_version", "flags", "trial_id"):
        assert after[name] == before_rec[name], name


def test_mailbox_refuses_malformed_json(controller):
    seg, mb, _reader = controller
    # a raw request that is not JSON (bypassing the client's encoder)
    data = b"{not json"
    seg.buf[_REQ_OFF:_REQ_OFF + len(data)] = data
    seg.header[H.REQ_LEN] = len(data)
    seq = int(seg.header[H.REQ_SEQ]) + 1
    seg.header[H.REQ_SEQ] = seq
    deadline = time.monotonic() + 10
    while int(seg.header[H.REP_SEQ]) != seq:
        assert time.monotonic() < deadline
        time.sleep(0.001)
    reply = json.loads(bytes(seg.buf[_REP_OFF:_REP_OFF + int(seg.header[H.REP_LEN])]))
    assert reply["accepted"] is False and "JSON" in reply["reason"]
    assert mb.send({"op": "trial_stop"}).reason == "no trial is running"   # still answering


CLIENT = r"""
import sys
from controller.runtime.ipc import MailboxClient, Segment

mb = MailboxClient(Segment.attach(sys.argv[1]))
for i in range(int(sys.argv[3])):
    op = f"probe-{sys.argv[2]}-{i}"
    r = mb.send({"op": op}, timeout_s=10)
    assert not r.accepted and repr(op) in r.reason, (op, r.reason)
print("ok")
"""


def test_mailbox_clients_in_several_processes_take_turns(controller):
    seg, mb, _reader = controller
    procs = [subprocess.Popen([sys.executable, "-c", CLIENT, seg.name, name, "40"], env=_env(),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name in ("a", "b", "c")]
    for i in range(40):
        r = mb.send({"op": f"probe-main-{i}"}, timeout_s=10)
        assert "'probe-main-" + str(i) + "'" in r.reason
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0 and out.strip() == "ok", err
