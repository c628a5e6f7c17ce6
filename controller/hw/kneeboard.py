"""The knee-board protocol: COBS framing, CRC-16/CCITT-FALSE, fixed-length messages.

The specification a firmware engineer implements is ``docs/board-protocol.md``; this module is its
host-side reference implementation and the emulator's codec. Frames, before COBS, are::

    msg_type u8 | seq u16 | t_us u32 | payload (fixed length per type) | crc u16

all little-endian, the CRC over every byte before it; on the wire each frame is COBS-encoded
and followed by one 0x00 delimiter, so a receiver resynchronises at the next 0x00 after any
corruption. Nothing in the decoder raises on bad input: a bad frame is dropped and counted.
"""

from __future__ import annotations

import binascii
import struct
from enum import IntEnum, IntFlag

#: The frame delimiter on the wire.
DELIMITER = 0x00
#: Bytes of the decoded header (msg_type, seq, t_us) and of the CRC trailer.
HEADER_BYTES = 7
CRC_BYTES = 2
#: Knee-encoder resolution of the ANGELAA (17-bit absolute).
KNEE_ENCODER_BITS = 17
#: Board-side command watchdog: no valid COMMAND for this long -> passive damping, us.
WATCHDOG_US = 10_000
#: Sampling period of the board, us.
SAMPLE_PERIOD_US = 1_000
#: Value an ARM frame must carry (guards against a stray frame re-arming the drive).
ARM_KEY = 0xA55A

_HEADER = struct.Struct("<BHI")
_CRC = struct.Struct("<H")


class MsgType(IntEnum):
    """Message types (``msg_type``); the direction is fixed per type."""

    SAMPLE = 0x01  # board -> host, every 1 ms
    HELLO = 0x02  # board -> host, at boot and on HELLO_REQUEST
    HELLO_REQUEST = 0x03  # host -> board
    COMMAND = 0x10  # host -> board, every 1 ms: actuation and heartbeat
    ESTOP = 0x11  # host -> board: latching stop
    ARM = 0x12  # host -> board: clears a software e-stop latch
    NACK = 0x7F  # either direction


class Status(IntFlag):
    """SAMPLE status bits (u16)."""

    ENCODER_CRC_ERROR = 0x0001
    ENCODER_ERROR = 0x0002  # encoder nError
    ENCODER_WARNING = 0x0004  # encoder nWarning
    ENCODER_STALE = 0x0008  # no fresh encoder read this cycle
    WATCHDOG_TRIPPED = 0x0010  # no valid COMMAND for WATCHDOG_US: passive damping
    DRIVE_ENABLED = 0x0020
    DRIVE_FAULT = 0x0040
    HW_ESTOP = 0x0080  # hardware e-stop input active
    LIMIT_SWITCH = 0x0100
    RESET = 0x0200  # board (re)booted since the last HELLO
    ESTOP_LATCHED = 0x0400  # a software ESTOP is latched until ARM


class Nack(IntEnum):
    """NACK error codes."""

    BAD_CRC = 1
    BAD_LENGTH = 2
    BAD_TYPE = 3
    BAD_VALUE = 4


#: Payload layout per message type (little-endian, fixed length).
PAYLOAD: dict[int, struct.Struct] = {
    MsgType.SAMPLE: struct.Struct("<IihH"),  # knee_counts, motor_counts, motor_current_mA, status
    MsgType.HELLO: struct.Struct("<HBBIH"),  # fw_version, knee_encoder_bits, proto_version, board_id, config_crc
    MsgType.HELLO_REQUEST: struct.Struct("<"),
    MsgType.COMMAND: struct.Struct("<hBBH"),  # current_setpoint_mA, mode, flags, ack_seq
    MsgType.ESTOP: struct.Struct("<B"),  # reason
    MsgType.ARM: struct.Struct("<H"),  # key (ARM_KEY)
    MsgType.NACK: struct.Struct("<HB"),  # offending seq, error code
}
PROTOCOL_VERSION = 1
#: Decoded frame length per message type, bytes (header + payload + CRC).
FRAME_BYTES = {t: HEADER_BYTES + s.size + CRC_BYTES for t, s in PAYLOAD.items()}
#: Longest decoded frame; a longer run of bytes without a delimiter is garbage.
MAX_FRAME_BYTES = max(FRAME_BYTES.values())
# COBS adds 1 byte per 254; the slack lets a slightly wrong length be reported as such
_MAX_ENCODED = MAX_FRAME_BYTES + 16


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0).

    ``crc16(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (Cheshire & Baker 1999); the result holds no 0x00 byte."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Decode one COBS block (without its delimiter); None if it is not valid COBS."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            return None
        block = data[i + 1:end]
        if 0 in block:
            return None
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(msg_type: int, seq: int, t_us: int, *payload: int) -> bytes:
    """Wire bytes of one frame: COBS(header | payload | crc) followed by the 0x00 delimiter.

    Parameters
    ----------
    msg_type : int
        A `MsgType`.
    seq : int
        Sender's frame counter, taken modulo 2**16.
    t_us : int
        Sender's microsecond clock, taken modulo 2**32.
    *payload : int
        The fields of ``PAYLOAD[msg_type]``, in order.
    """
    body = _HEADER.pack(msg_type, seq & 0xFFFF, t_us & 0xFFFFFFFF) + PAYLOAD[msg_type].pack(*payload)
    return cobs_encode(body + _CRC.pack(crc16(body))) + b"\x00"


def parse_frame(decoded: bytes) -> tuple[int, int, int, tuple] | int:
    """Check and unpack one decoded frame.

    Returns
    -------
    (msg_type, seq, t_us, payload) on success, else the `Nack` code of the problem.
    """
    n = len(decoded)
    if n < HEADER_BYTES + CRC_BYTES:
        return Nack.BAD_LENGTH
    if crc16(decoded[:-2]) != _CRC.unpack_from(decoded, n - 2)[0]:
        return Nack.BAD_CRC
    msg_type, seq, t_us = _HEADER.unpack_from(decoded, 0)
    layout = PAYLOAD.get(msg_type)
    if layout is None:
        return Nack.BAD_TYPE
    if n != HEADER_BYTES + layout.size + CRC_BYTES:
        return Nack.BAD_LENGTH
    return msg_type, seq, t_us, layout.unpack_from(decoded, HEADER_BYTES)


class FrameDecoder:
    """Streaming decoder: feed it bytes as they arrive, take whole checked frames out.

    Never raises on input; every rejected frame is counted by cause. Frames come out in
    arrival order. ``accept`` restricts the message types this end expects (others are
    counted as ``bad_type``).
    """

    __slots__ = ("_buf", "_accept", "frames", "bad_crc", "bad_length", "bad_type",
                 "bad_cobs", "overflow", "seq_gaps", "_last_seq", "last_error")

    def __init__(self, accept: frozenset[int] | None = None) -> None:
        self._buf = bytearray()
        self._accept = accept
        self.frames = 0
        self.bad_crc = 0
        self.bad_length = 0
        self.bad_type = 0
        self.bad_cobs = 0
        self.overflow = 0
        self.seq_gaps = 0
        self._last_seq = -1
        #: (code, seq or -1) of the last rejected frame, for NACKs.
        self.last_error = (0, -1)

    def feed(self, data: bytes) -> None:
        """Append received bytes."""
        self._buf += data
        if len(self._buf) > 4 * _MAX_ENCODED and DELIMITER not in self._buf:
            # no delimiter in far more than a frame: keep only a frame's worth of tail
            self.overflow += 1
            del self._buf[:-_MAX_ENCODED]

    def next(self) -> tuple[int, int, int, tuple] | None:
        """The next valid frame ``(msg_type, seq, t_us, payload)``, or None when none is complete."""
        buf = self._buf
        while True:
            end = buf.find(0)
            if end < 0:
                if len(buf) > _MAX_ENCODED:
                    self.overflow += 1
                    buf.clear()
                return None
            chunk = bytes(buf[:end])
            del buf[:end + 1]
            if not chunk:
                continue  # back-to-back delimiters are legal padding
            if len(chunk) > _MAX_ENCODED:
                self.overflow += 1
                continue
            decoded = cobs_decode(chunk)
            if decoded is None:
                self.bad_cobs += 1
                self.last_error = (Nack.BAD_LENGTH, -1)
                continue
            res = parse_frame(decoded)
            if isinstance(res, int):
                self._rejected(res, decoded)
                continue
            if self._accept is not None and res[0] not in self._accept:
                self.bad_type += 1
                self.last_error = (int(Nack.BAD_TYPE), res[1])
                continue
            self.frames += 1
            seq = res[1]
            if self._last_seq >= 0 and seq != (self._last_seq + 1) & 0xFFFF:
                self.seq_gaps += 1
            self._last_seq = seq
            return res

    def _rejected(self, code: int, decoded: bytes) -> None:
        if code == Nack.BAD_CRC:
            self.bad_crc += 1
        elif code == Nack.BAD_LENGTH:
            self.bad_length += 1
        else:
            self.bad_type += 1
        seq = decoded[1] | decoded[2] << 8 if len(decoded) >= 3 else -1
        self.last_error = (int(code), seq)

    @property
    def corrupt(self) -> int:
        """All rejected frames."""
        return self.bad_crc + self.bad_length + self.bad_type + self.bad_cobs + self.overflow

    def pending(self) -> bytes:
        """Bytes received but not yet decoded (to hand a synchronised stream to another decoder)."""
        return bytes(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes and the sequence history (after a reconnect); keep the counts."""
        self._buf.clear()
        self._last_seq = -1
