"""Yost 3-Space binary protocol 2.0: byte vectors from the vendor manual's examples, stream decoding and
fuzzing, and the driver against the emulated sensor on a real pty."""

from __future__ import annotations

import math
import struct
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.errors import PlantError
from controller.hw import yost
from controller.hw.emulators import EmulatorRig


@pytest.mark.parametrize("packet,expected", [
    (yost.command(0x00), "F7 00 00"),
    (yost.command(0x26), "F7 26 26"),
    (yost.command(0x25), "F7 25 25"),
    (yost.command(0x60), "F7 60 60"),
    (yost.set_streaming_slots((0x26, 0x27, *[0xFF] * 6), header=False), "F7 50 26 27 FF FF FF FF FF FF 97"),
    (yost.set_streaming_timing(1000, header=False), "F7 52 00 00 03 E8 FF FF FF FF 00 00 00 00 39"),
    (yost.set_response_header(0x4F), "F7 DD 00 00 00 4F 2C"),
    (yost.command(0x55, header=True), "F9 55 55"),
    (yost.command(0x56), "F7 56 56"),
])
def test_command_vectors(packet, expected):
    assert packet == bytes.fromhex(expected)


def test_stream_packet_layout():
    pkt = yost.stream_packet(123456, (0.1, -0.2, 0.3), (0.0, 1.0, 0.0))
    assert len(pkt) == yost.PACKET_BYTES == 32
    status, ts, echo, cks, length = struct.unpack(">BIBBB", pkt[:8])
    assert (status, ts, echo, length) == (0, 123456, 0xFF, 24)
    assert cks == sum(pkt[8:]) % 256
    dec = yost.YostStream()
    dec.feed(pkt)
    t, values = dec.next()
    assert t == 123456
    assert values == pytest.approx((0.1, -0.2, 0.3, 0.0, 1.0, 0.0), abs=1e-7)


def _packets(n):
    return [yost.stream_packet(1000 * i, (0.01 * i, 0.0, -0.5), (0.1, 0.9, 0.01 * i)) for i in range(n)]


def _drain(dec):
    out = []
    while (p := dec.next()) is not None:
        out.append(p)
    return out


def test_resync_after_garbage_and_checksum_errors():
    pk = _packets(5)
    bad = bytearray(pk[2])
    bad[12] ^= 0x40  # data byte: the checksum no longer matches
    stream = b"\x00\xff\x12" + pk[0] + pk[1][:17] + bytes(bad) + pk[3] + pk[4]
    dec = yost.YostStream()
    dec.feed(stream)
    assert [p[0] for p in _drain(dec)] == [0, 3000, 4000]
    assert dec.packets == 3
    assert dec.bad_checksum + dec.bad_header >= 2
    assert dec.skipped_bytes == len(stream) - 3 * 32


def _assert_genuine(packets, stream: bytes):
    for t, values in packets:
        data = struct.pack(">6f", *values)
        assert yost.HEADER.pack(0, t, 0xFF, sum(data) % 256, 24) + data in stream


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=800))
def test_fuzz_random_bytes_never_raise(data):
    dec = yost.YostStream()
    got = []
    for i in range(0, len(data), 37):
        dec.feed(data[i:i + 37])
        got += _drain(dec)
    _assert_genuine(got, data)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 30), st.lists(st.tuples(st.sampled_from(["flip", "insert", "delete"]),
                                               st.integers(0, 10_000), st.integers(1, 255)),
                                     max_size=6))
def test_fuzz_mutated_streams(n, mutations):
    pk = _packets(n)
    stream = bytearray(b"".join(pk))
    for kind, pos, val in mutations:
        i = pos % (len(stream) + 1)
        if kind == "insert":
            stream.insert(i, val)
        elif i < len(stream):
            if kind == "flip":
                stream[i] ^= val
            else:
                del stream[i]
    dec = yost.YostStream()
    dec.feed(bytes(stream))
    got = _drain(dec)
    _assert_genuine(got, bytes(stream))
    # Only checksum-valid packets come out. The 2.0 protocol's additive checksum covers the
    # data, not the header, and misses e.g. a byte shift over zero bytes, so a packet can be
    # checksum-valid and still wrong: YostSensor adds timestamp and range plausibility.
    # a mutation spoils the packet it hits and at most the next one while resynchronising
    assert len(got) >= n - 2 * len(mutations)


# --- the driver against the emulated sensor on a pty ------------------------------------------

@pytest.fixture
def rig():
    # The walking simulator's smooth leg: the virtual patient's contact impacts and falls can exceed
    # the sensor's range, which the driver rightly counts as implausible; here only injected faults count.
    r = EmulatorRig(walk=True, process=False, physics="walking").start()
    yield r
    r.stop()


def _sensor(rig, name="thigh_right", **kw):
    imu = rig.profile.imus[name]
    return yost.YostSensor(imu.port, imu.baud, serial_number=kw.pop("serial_number", imu.serial_number), **kw)


def _poll_for(s, seconds):
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        n += s.poll(time.monotonic_ns())
        time.sleep(0.001)
    return n


def _poll_until(s, pred, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s.poll(time.monotonic_ns())
        if pred():
            return True
        time.sleep(0.001)
    return False


def test_driver_configures_and_streams(rig):
    s = _sensor(rig)
    try:
        s.configure()
        assert s.serial_number == rig.profile.imus["thigh_right"].serial_number
        n0 = s.stats()["packets"]
        assert _poll_until(s, lambda: s.stats()["packets"] > n0 + 100, 10.0)  # the count, not the timing
        st = s.stats()
        assert st["bad_checksum"] == 0 and st["bad_header"] == 0
        assert s.health(time.monotonic_ns()) == "ok"
        gz = s.gyro_rad_s[2]
        ax, ay = s.accel_g[:2]
        assert 0.3 < math.hypot(ax, ay) < 2.0 and abs(gz) < 10  # walking thigh, g and rad/s
    finally:
        s.close()


def test_driver_refuses_the_wrong_sensor(rig):
    s = _sensor(rig, serial_number=0xDEAD)
    with pytest.raises(PlantError, match="expects"):
        s.configure()
    s.close()


def test_driver_faults_counted_and_reported(rig):
    # every check waits for its condition (a busy machine starves the emulator's thread), and each
    # timed fault lasts far longer than its detection (50 ms, 50 packets) so that a pause of this
    # process for a few hundred ms still looks inside it
    s = _sensor(rig)
    health = lambda: s.health(time.monotonic_ns())  # noqa: E731
    try:
        s.configure()
        _poll_for(s, 0.05)
        rig.inject("thigh_right", "bad_checksum", count=5)
        assert _poll_until(s, lambda: s.stats()["bad_checksum"] >= 5, 10.0)
        rig.inject("thigh_right", "wrong_length", count=3)
        assert _poll_until(s, lambda: s.stats()["bad_header"] >= 3, 10.0)
        assert s.stats()["bad_checksum"] == 5
        assert s.stats()["implausible"] == 0
        rig.inject("thigh_right", "garbage", count=500)
        n0 = s.stats()["packets"]
        assert _poll_until(s, lambda: s.stats()["packets"] > n0 + 20, 10.0)  # resynchronised after the burst
        rig.inject("thigh_right", "stall", duration_s=3.0)
        assert _poll_until(s, lambda: health() == "dead", 2.5)  # dead_s = 50 ms
        assert _poll_until(s, lambda: health() == "ok", 10.0)  # the stall ended
        rig.inject("thigh_right", "stuck", duration_s=3.0)
        assert _poll_until(s, lambda: health() == "stuck", 2.5)
        assert s.stats()["stuck_events"] == 1
        rig.inject("thigh_right", "unplug")
        assert _poll_until(s, lambda: health() == "down", 10.0)
        assert s.stats()["io_errors"] == 1
    finally:
        s.close()
