"""Knee-board protocol: fixed byte vectors (docs/board-protocol.md) and fuzzing of the decoder."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.hw import kneeboard as kb


def test_crc_check_value():
    assert kb.crc16(b"123456789") == 0x29B1


def test_cobs_example_and_edge_cases():
    assert kb.cobs_encode(bytes.fromhex("11220033")) == bytes.fromhex("0311220233")
    assert kb.cobs_encode(b"") == b"\x01"
    assert kb.cobs_encode(b"\x00") == b"\x01\x01"
    run = bytes(range(1, 255))  # 254 non-zero bytes: one full block
    assert kb.cobs_encode(run) == b"\xff" + run + b"\x01"
    for data in (b"", b"\x00", b"\x00\x00", run, run + b"\x00", bytes(300), bytes(range(256)) * 2):
        enc = kb.cobs_encode(data)
        assert 0 not in enc
        assert kb.cobs_decode(enc) == data


def test_cobs_decode_rejects_bad_blocks():
    assert kb.cobs_decode(b"\x05\x11") is None  # code runs past the end
    assert kb.cobs_decode(b"\x03\x11\x00") is None  # a zero inside a block


def test_sample_frame_vector():
    # a worked SAMPLE vector: seq 513, t 123456789 us, knee 0x1F3A5, motor -12345, 1500 mA, status 0x21
    wire = kb.encode_frame(kb.MsgType.SAMPLE, 513, 123456789, 0x1F3A5, -12345, 1500, 0x0021)
    assert wire == bytes.fromhex("0B0101 0215CD5B07A5F3 0108C7CFFFFFDC0521 037B72 00".replace(" ", ""))
    assert len(wire) == 23
    dec = kb.FrameDecoder()
    dec.feed(wire)
    assert dec.next() == (kb.MsgType.SAMPLE, 513, 123456789, (0x1F3A5, -12345, 1500, 0x0021))


def test_command_frame_layout():
    wire = kb.encode_frame(kb.MsgType.COMMAND, 7, 1000, -2500, 2, 0, 513)
    decoded = kb.cobs_decode(wire[:-1])
    assert decoded[:7] == struct.pack("<BHI", 0x10, 7, 1000)
    assert decoded[7:13] == struct.pack("<hBBH", -2500, 2, 0, 513)
    assert struct.unpack("<H", decoded[13:])[0] == kb.crc16(decoded[:13])
    assert len(decoded) == kb.FRAME_BYTES[kb.MsgType.COMMAND] == 15


@pytest.mark.parametrize("msg_type,payload", [
    (kb.MsgType.SAMPLE, (131071, -(1 << 31), -32768, 0xFFFF)),
    (kb.MsgType.HELLO, (0x0100, 17, 1, 0xDEADBEEF, 0x1234)),
    (kb.MsgType.HELLO_REQUEST, ()),
    (kb.MsgType.COMMAND, (32767, 1, 0, 65535)),
    (kb.MsgType.ESTOP, (3,)),
    (kb.MsgType.ARM, (kb.ARM_KEY,)),
    (kb.MsgType.NACK, (42, kb.Nack.BAD_CRC)),
])
def test_round_trip_every_type(msg_type, payload):
    dec = kb.FrameDecoder()
    dec.feed(kb.encode_frame(msg_type, 65535, 0xFFFFFFFF, *payload))
    assert dec.next() == (msg_type, 65535, 0xFFFFFFFF, payload)
    assert dec.corrupt == 0


def _samples(n, seq0=0):
    return [kb.encode_frame(kb.MsgType.SAMPLE, seq0 + i, 1000 * i, 1000 + i, -i, i, 0) for i in range(n)]


def _drain(dec):
    out = []
    while (fr := dec.next()) is not None:
        out.append(fr)
    return out


def test_byte_by_byte_and_counting():
    frames = _samples(5)
    dec = kb.FrameDecoder()
    got = []
    for b in b"".join(frames):
        dec.feed(bytes((b,)))
        got += _drain(dec)
    assert [g[1] for g in got] == [0, 1, 2, 3, 4]
    assert dec.frames == 5 and dec.corrupt == 0 and dec.seq_gaps == 0


def test_corrupt_frames_are_dropped_and_counted_by_cause():
    good = _samples(4)
    bad_crc = bytearray(good[1])
    bad_crc[4] ^= 0x01  # a data byte (t_us), not a COBS code byte
    body = struct.pack("<BHI", kb.MsgType.SAMPLE, 9, 0) + b"\x01" * 13  # one byte too long
    bad_len = kb.cobs_encode(body + struct.pack("<H", kb.crc16(body))) + b"\x00"
    body = struct.pack("<BHI", 0x42, 9, 0)
    bad_type = kb.cobs_encode(body + struct.pack("<H", kb.crc16(body))) + b"\x00"
    stream = good[0] + bytes(bad_crc) + bad_len + b"\x13\x37garbage" + b"\x00" + bad_type + good[2] + good[3]
    dec = kb.FrameDecoder()
    dec.feed(stream)
    assert [g[1] for g in _drain(dec)] == [0, 2, 3]
    assert dec.bad_crc == 1  # the bit flip
    assert dec.bad_cobs == 1  # the garbage: its first code byte runs past its end
    assert dec.bad_length == 1 and dec.bad_type == 1
    assert dec.corrupt == 4
    assert dec.seq_gaps == 1  # 0 -> 2


def test_accept_filter_and_overflow():
    dec = kb.FrameDecoder(accept=frozenset({kb.MsgType.COMMAND}))
    dec.feed(_samples(1)[0])
    assert dec.next() is None and dec.bad_type == 1
    dec.feed(b"\x01" * 1000)  # no delimiter for far longer than a frame
    assert dec.next() is None and dec.overflow >= 1
    dec.feed(b"\x00" + kb.encode_frame(kb.MsgType.COMMAND, 1, 2, 3, 2, 0, 4))
    assert dec.next() == (kb.MsgType.COMMAND, 1, 2, (3, 2, 0, 4))


def _assert_genuine(frames, stream: bytes):
    """Every yielded frame is literally in the stream, whole, with a valid CRC."""
    for msg_type, seq, t_us, payload in frames:
        wire = kb.encode_frame(msg_type, seq, t_us, *payload)
        assert wire in b"\x00" + stream + b"\x00"  # the bytes re-encode to a frame that is there
        decoded = kb.cobs_decode(wire[:-1])
        assert kb.crc16(decoded[:-2]) == struct.unpack("<H", decoded[-2:])[0]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=20))
def test_fuzz_random_bytes_never_raise(data, cuts):
    dec = kb.FrameDecoder()
    got = []
    pos = 0
    for c in [*cuts, len(data)]:
        dec.feed(data[pos:pos + c])
        pos += c
        got += _drain(dec)
    dec.feed(data[pos:])
    got += _drain(dec)
    _assert_genuine(got, data)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 30), st.lists(st.tuples(st.sampled_from(["flip", "insert", "delete"]),
                                               st.integers(0, 10_000), st.integers(0, 255)),
                                     max_size=8))
def test_fuzz_mutated_streams(n, mutations):
    frames = _samples(n, seq0=100)
    stream = bytearray(b"".join(frames))
    for kind, pos, val in mutations:
        i = pos % (len(stream) + 1)
        if kind == "insert":
            stream.insert(i, val)
        elif i < len(stream):
            if kind == "flip":
                stream[i] ^= val or 1
            else:
                del stream[i]
    dec = kb.FrameDecoder()
    dec.feed(bytes(stream))
    got = _drain(dec)
    _assert_genuine(got, bytes(stream))
    originals = {kb.encode_frame(*g[:3], *g[3]) for g in got}
    assert originals <= set(frames)  # nothing invented: a mutation never yields a "new" frame
    # each mutation spoils at most two frames (deleting a delimiter merges two)
    assert len(got) >= n - 2 * len(mutations)
