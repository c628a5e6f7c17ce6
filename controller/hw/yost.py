"""Yost Labs / YEI 3-Space sensor, binary protocol 2.0: commands, streaming, the driver.

Protocol facts are from the Yost Labs 3-Space Sensor User's Manual, chapter "3-Space Sensor
Usage/Protocol" (firmware 2.0 generation): a command is
``[start] [cmd] [args, big-endian] [checksum]`` with checksum = sum of the bytes after the
start byte, mod 256; 0xF7 answers with bare data, 0xF9 with the response header. We stream
corrected gyro (0x26, rad/s) and corrected accelerometer (0x27, g) with the 0x4F header
``>BIBBB`` = status, timestamp_us, echo (0xFF when streamed), data checksum, data length.

`YostStream` is the codec half (no I/O). `YostSensor` owns one serial port: `configure` is the
blocking set-up run outside the tick (or by a reconnect thread); `poll` is the tick half, a
raw non-blocking ``os.read`` that never raises and never blocks.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import termios
import time

import serial

START = 0xF7  # wired command, bare reply
START_WITH_HEADER = 0xF9  # wired command, reply with the response header

GET_TARED_ORIENTATION_AS_QUATERNION = 0x00
GET_CORRECTED_GYRO_RATE = 0x26
GET_CORRECTED_ACCELEROMETER_VECTOR = 0x27
SET_STREAMING_SLOTS = 0x50
SET_STREAMING_TIMING = 0x52
START_STREAMING = 0x55
STOP_STREAMING = 0x56
UPDATE_CURRENT_TIMESTAMP = 0x5F
TARE_WITH_CURRENT_ORIENTATION = 0x60
SET_WIRED_RESPONSE_HEADER_BITFIELD = 0xDD
GET_WIRED_RESPONSE_HEADER_BITFIELD = 0xDE
GET_HARDWARE_VERSION_STRING = 0xE6
GET_SERIAL_NUMBER = 0xED

#: success | timestamp | command echo | data checksum | data length
HEADER_BITS = 0x4F
HEADER = struct.Struct(">BIBBB")
STREAM_ECHO = 0xFF
#: Streaming slots: corrected gyro then corrected accelerometer, rest empty.
SLOTS = (GET_CORRECTED_GYRO_RATE, GET_CORRECTED_ACCELEROMETER_VECTOR, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF)
STREAM_DATA = struct.Struct(">6f")  # gyro x y z rad/s, accel x y z g
PACKET_BYTES = HEADER.size + STREAM_DATA.size
#: Streaming rates above 1 kHz are clamped by the firmware.
MIN_INTERVAL_US = 1000


def checksum(body: bytes) -> int:
    """Additive checksum of the bytes after the start byte, mod 256."""
    return sum(body) & 0xFF


def command(cmd: int, args: bytes = b"", *, header: bool = False) -> bytes:
    """Bytes of one binary command packet.

    >>> command(0x26).hex(" ")
    'f7 26 26'
    """
    body = bytes((cmd,)) + args
    return bytes((START_WITH_HEADER if header else START,)) + body + bytes((checksum(body),))


def set_streaming_slots(slots=SLOTS, *, header: bool = True) -> bytes:
    """0x50 with eight slot command bytes (0xFF = empty)."""
    return command(SET_STREAMING_SLOTS, bytes(slots), header=header)


def set_streaming_timing(interval_us: int, duration_us: int = 0xFFFFFFFF, delay_us: int = 0,
                         *, header: bool = True) -> bytes:
    """0x52 ``>III``: interval, duration (0xFFFFFFFF = until stopped), delay, all us."""
    return command(SET_STREAMING_TIMING, struct.pack(">III", interval_us, duration_us, delay_us),
                   header=header)


def set_response_header(bits: int = HEADER_BITS) -> bytes:
    """0xDD with the 32-bit header bitfield (sent with 0xF7: there is no other ack)."""
    return command(SET_WIRED_RESPONSE_HEADER_BITFIELD, struct.pack(">I", bits))


def stream_packet(timestamp_us: int, gyro_rad_s, accel_g, *, status: int = 0) -> bytes:
    """One streamed packet as the sensor sends it (header 0x4F, echo 0xFF); for emulators."""
    data = STREAM_DATA.pack(*gyro_rad_s, *accel_g)
    return HEADER.pack(status, timestamp_us & 0xFFFFFFFF, STREAM_ECHO, checksum(data), len(data)) + data


class YostStream:
    """Streaming-packet decoder with resynchronisation; never raises on input.

    Without a delimiter, a packet is recognised by its header (status 0, echo 0xFF, the
    expected length) and accepted only if the data checksum matches; otherwise one byte is
    skipped and the search goes on. Counts: ``packets``, ``bad_checksum``, ``bad_header``
    (a candidate start that did not fit), ``skipped_bytes``, ``failures`` (status != 0).

    The 2.0 checksum is additive and covers the data only, so a corrupt timestamp, or a byte
    shift over zero bytes, can pass it; `YostSensor` adds timestamp and range plausibility.
    """

    __slots__ = ("_buf", "packets", "bad_checksum", "bad_header", "skipped_bytes", "failures")

    def __init__(self) -> None:
        self._buf = bytearray()
        self.packets = 0
        self.bad_checksum = 0
        self.bad_header = 0
        self.skipped_bytes = 0
        self.failures = 0

    def feed(self, data: bytes) -> None:
        """Append received bytes (the buffer is bounded)."""
        self._buf += data
        if len(self._buf) > 16384:
            drop = len(self._buf) - 8192  # only when nobody has read for many packets
            self.skipped_bytes += drop
            del self._buf[:drop]

    def next(self) -> tuple[int, tuple] | None:
        """The next valid packet ``(timestamp_us, (gx, gy, gz, ax, ay, az))`` or None."""
        buf = self._buf
        n_data = STREAM_DATA.size
        while len(buf) >= PACKET_BYTES:
            status, t_us, echo, cks, length = HEADER.unpack_from(buf, 0)
            if echo != STREAM_ECHO or length != n_data or status not in (0, 1):
                self.bad_header += 1
                self._skip()
                continue
            if checksum(buf[HEADER.size:PACKET_BYTES]) != cks:
                self.bad_checksum += 1
                self._skip()
                continue
            if status != 0:
                self.failures += 1
                del buf[:PACKET_BYTES]
                continue
            values = STREAM_DATA.unpack_from(buf, HEADER.size)
            del buf[:PACKET_BYTES]
            self.packets += 1
            return t_us, values
        return None

    def _skip(self) -> None:
        # jump to the next byte that could be an echo 0xFF at header offset 5
        buf = self._buf
        j = buf.find(STREAM_ECHO, 6)
        drop = len(buf) if j < 0 else j - 5
        drop = max(drop, 1)
        self.skipped_bytes += drop
        del buf[:drop]

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect); keep the counts."""
        self._buf.clear()


def make_nonblocking(fd: int) -> None:
    """Raw tick I/O on a port pyserial configured: O_NONBLOCK and VMIN=1, VTIME=0.

    pyserial leaves VMIN=0, under which ``os.read`` returns b"" when no byte waits; with VMIN=1
    an empty port raises BlockingIOError and b"" (or EIO) means the device is gone.
    """
    attrs = termios.tcgetattr(fd)
    attrs[6][termios.VMIN] = 1
    attrs[6][termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    os.set_blocking(fd, False)


#: Beyond the 3-Space full-scale ranges (2000 deg/s, 8 g) with margin: a corrupt packet.
GYRO_MAX_RAD_S = 40.0
ACCEL_MAX_G = 16.0


def _plausible(values: tuple) -> bool:
    gx, gy, gz, ax, ay, az = values
    g, a = GYRO_MAX_RAD_S, ACCEL_MAX_G
    # written so that NaN fails every comparison
    return (-g < gx < g and -g < gy < g and -g < gz < g
            and -a < ax < a and -a < ay < a and -a < az < a)


class YostSensor:
    """One 3-Space sensor on its own serial port, streaming gyro and accelerometer.

    Parameters
    ----------
    port : str
        Device path (a stable symlink such as /dev/serial/by-id/..., or a pty).
    baud : int
        Line rate, baud (the sensor must already be set to it).
    interval_us : int
        Streaming interval, us (>= 1000).
    serial_number : int or None
        Expected serial number; a different sensor on the port is refused.
    dead_s : float
        No valid packet for this long marks the sensor dead, s.
    stuck_packets : int
        This many consecutive identical samples mark it stuck.

    Notes
    -----
    After `configure`, `poll(now_ns)` reads whatever bytes are waiting and updates
    ``gyro_rad_s``, ``accel_g``, ``t_ns`` (host time the latest valid packet was read, ns),
    ``timestamp_us`` (sensor clock, unwrapped). A dead, stalled or stuck sensor keeps its old
    ``t_ns``, so its age grows and the safety layer reacts; `health` names the fault.
    """

    def __init__(self, port: str, baud: int = 921600, interval_us: int = 1000, *,
                 serial_number: int | None = None, dead_s: float = 0.05, stuck_packets: int = 50):
        if interval_us < MIN_INTERVAL_US:
            raise ValueError(f"interval_us={interval_us}: the 3-Space firmware clamps below 1000 us")
        self.port = port
        self.baud = baud
        self.interval_us = interval_us
        self.expected_serial = serial_number
        self.dead_ns = int(dead_s * 1e9)
        self.stuck_packets = stuck_packets
        self.stream = YostStream()
        self.serial: serial.Serial | None = None
        self.fd = -1
        self.serial_number = -1
        self.gyro_rad_s = (math.nan, math.nan, math.nan)
        self.accel_g = (math.nan, math.nan, math.nan)
        self.t_ns = 0
        self.timestamp_us = 0
        self.stalled = 0  # packets whose sensor timestamp did not advance
        self.stuck = 0  # consecutive identical samples
        self.stuck_events = 0
        self.timestamp_jumps = 0
        self.implausible = 0
        self.io_errors = 0
        self.reconnects = 0
        self.new_samples = 0  # valid packets in the last poll
        self._last_raw_ts = -1
        self._last_values: tuple | None = None

    # --- set-up (blocking, never in the tick) ---------------------------------------------

    def open(self) -> None:
        """Open the port with pyserial (exclusive, raw) and keep its fd for raw I/O."""
        self.serial = serial.Serial(self.port, self.baud, timeout=0.2, write_timeout=1.0,
                                    exclusive=True)
        self.fd = self.serial.fileno()

    def configure(self, *, tare: bool = False, reply_timeout_s: float = 0.3) -> None:
        """Stop any stream, check identity, set header, slots and timing, start streaming.

        Raises
        ------
        PlantError
            The sensor did not answer, is the wrong one, or refused a setting.
        """
        from ..errors import PlantError

        if self.serial is None:
            self.open()
        s = self.serial
        s.timeout = reply_timeout_s
        s.write(command(STOP_STREAMING))
        time.sleep(0.05)
        s.reset_input_buffer()
        s.write(command(GET_SERIAL_NUMBER))
        reply = s.read(4)
        if len(reply) != 4:
            raise PlantError(f"{self.port}: no answer from a 3-Space sensor (serial number request); "
                             "check the cable, power and baud rate")
        self.serial_number = struct.unpack(">I", reply)[0]
        if self.expected_serial is not None and self.serial_number != self.expected_serial:
            raise PlantError(f"{self.port}: found IMU serial {self.serial_number:#010x}, the profile "
                             f"expects {self.expected_serial:#010x}; fix the port mapping")
        s.write(set_response_header())
        s.write(command(GET_WIRED_RESPONSE_HEADER_BITFIELD))
        reply = s.read(4)
        if reply != struct.pack(">I", HEADER_BITS):
            raise PlantError(f"{self.port}: response header not accepted (read back {reply.hex()})")
        steps = [set_streaming_slots(), set_streaming_timing(self.interval_us)]
        if tare:
            steps.append(command(TARE_WITH_CURRENT_ORIENTATION, header=True))
        steps.append(command(UPDATE_CURRENT_TIMESTAMP, struct.pack(">I", 0), header=True))
        for pkt in steps:
            s.write(pkt)
            hdr = s.read(HEADER.size)
            if len(hdr) != HEADER.size or hdr[0] != 0 or hdr[5] != pkt[1]:
                raise PlantError(f"{self.port}: command 0x{pkt[1]:02X} refused or unanswered "
                                 f"(header {hdr.hex()})")
        self.stream.reset()
        self._last_raw_ts = -1
        s.write(command(START_STREAMING, header=True))
        hdr = s.read(HEADER.size)
        if len(hdr) != HEADER.size or hdr[0] != 0 or hdr[5] != START_STREAMING:
            raise PlantError(f"{self.port}: start streaming refused or unanswered (header {hdr.hex()})")
        make_nonblocking(self.fd)

    def close(self) -> None:
        """Stop streaming if possible and close the port; idempotent."""
        s, self.serial, self.fd = self.serial, None, -1
        if s is not None:
            with contextlib.suppress(OSError, serial.SerialException, ValueError):
                os.set_blocking(s.fileno(), True)
                s.write_timeout = 0.05
                s.write(command(STOP_STREAMING))
            with contextlib.suppress(OSError, serial.SerialException):
                s.close()

    # --- the tick ----------------------------------------------------------------------------

    def _read(self) -> bytes:
        """The bytes waiting on the port (b"" if none); an I/O error or EOF marks the link down."""
        fd = self.fd
        if fd < 0:
            return b""
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self.io_errors += 1
            self.fd = -1
        return data

    def _unwrap_timestamp(self, raw_ts: int) -> None:
        """Advance `timestamp_us` by this packet's 32-bit sensor timestamp."""
        if self._last_raw_ts >= 0:
            d_us = (raw_ts - self._last_raw_ts) & 0xFFFFFFFF
            if d_us > 100 * self.interval_us:
                # the 2.0 checksum does not cover the header: a corrupt timestamp (or a
                # sensor reset) is taken as one interval
                self.timestamp_jumps += 1
                d_us = self.interval_us
            self.timestamp_us += d_us
        self._last_raw_ts = raw_ts

    def poll(self, now_ns: int) -> int:
        """Read waiting bytes without blocking and decode them; return the new valid samples.

        Real-time: no blocking, no exceptions; an I/O error marks the link down (``fd = -1``).
        """
        self.new_samples = 0
        data = self._read()
        if not data:
            return 0
        stream = self.stream
        stream.feed(data)
        n = 0
        while True:
            pkt = stream.next()
            if pkt is None:
                break
            raw_ts, values = pkt
            if not _plausible(values):
                self.implausible += 1
                continue
            if raw_ts == self._last_raw_ts:
                self.stalled += 1
                continue
            self._unwrap_timestamp(raw_ts)
            if values == self._last_values:
                self.stuck += 1
                if self.stuck == self.stuck_packets:
                    self.stuck_events += 1
                if self.stuck >= self.stuck_packets:
                    continue  # a frozen sensor does not refresh t_ns
            else:
                self.stuck = 0
                self._last_values = values
            self.gyro_rad_s = values[0:3]
            self.accel_g = values[3:6]
            self.t_ns = now_ns
            n += 1
        self.new_samples = n
        return n

    def health(self, now_ns: int) -> str:
        """'ok', 'down' (port lost), 'stuck' (frozen values) or 'dead' (no valid packet)."""
        if self.fd < 0:
            return "down"
        if self.stuck >= self.stuck_packets:
            return "stuck"
        if now_ns - self.t_ns > self.dead_ns:
            return "dead"
        return "ok"

    def stats(self) -> dict:
        """Counters of this sensor (not for the tick: allocates)."""
        st = self.stream
        return {"port": self.port, "serial_number": self.serial_number, "packets": st.packets,
                "bad_checksum": st.bad_checksum, "bad_header": st.bad_header,
                "skipped_bytes": st.skipped_bytes, "failures": st.failures,
                "stalled": self.stalled, "stuck_events": self.stuck_events,
                "timestamp_jumps": self.timestamp_jumps, "implausible": self.implausible,
                "io_errors": self.io_errors, "reconnects": self.reconnects}
