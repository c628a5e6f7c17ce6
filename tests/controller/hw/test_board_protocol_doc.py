"""docs/board-protocol.md stays true: its byte vectors and its CRC reference match the code."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from controller.hw import kneeboard as kb

DOC = (Path(__file__).resolve().parents[3] / "docs" / "board-protocol.md").read_text()
M = kb.MsgType

VECTORS = [
    (M.SAMPLE, 513, 123456789, (0x1F3A5, -12345, 1500, 0x0021)),
    (M.COMMAND, 7, 5000, (-2500, 2, 0, 513)),
    (M.ESTOP, 8, 5100, (1,)),
    (M.ARM, 9, 5200, (kb.ARM_KEY,)),
    (M.HELLO_REQUEST, 0, 0, ()),
    (M.HELLO, 0, 0, (0x0100, 17, 1, 0x0A0E1AA0, 0)),
    (M.NACK, 3, 777, (42, 1)),
]


@pytest.mark.parametrize("msg_type,seq,t_us,payload", VECTORS, ids=[v[0].name for v in VECTORS])
def test_documented_vector(msg_type, seq, t_us, payload):
    wire = kb.encode_frame(msg_type, seq, t_us, *payload)
    assert wire.hex(" ").upper() in DOC
    assert len(kb.cobs_decode(wire[:-1])) == kb.FRAME_BYTES[msg_type]
    dec = kb.FrameDecoder()
    dec.feed(wire)
    assert dec.next() == (msg_type, seq, t_us, payload)


def test_documented_lengths():
    for msg_type, n in kb.FRAME_BYTES.items():
        assert f"| {n} |" in DOC.split(f"| 0x{int(msg_type):02X} |")[1].split("\n")[0]


def _crc_bitwise(data: bytes) -> int:
    # the C reference of docs/board-protocol.md, transcribed
    c = 0xFFFF
    for b in data:
        c ^= b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
    return c


def test_crc_reference_matches():
    rng = random.Random(3)
    assert _crc_bitwise(b"123456789") == 0x29B1 == kb.crc16(b"123456789")
    for n in range(0, 64):
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert _crc_bitwise(data) == kb.crc16(data)


def test_watchdog_and_period_constants_documented():
    assert kb.WATCHDOG_US == 10_000 and "**10 ms**" in DOC
    assert kb.SAMPLE_PERIOD_US == 1_000 and "every **1 ms**" in DOC
    assert kb.ARM_KEY == 0xA55A and "0xA55A" in DOC
