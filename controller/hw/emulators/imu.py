"""The emulated Yost 3-Space IMU (binary protocol 2.0) on one segment."""

from __future__ import annotations

import math
import struct
from typing import ClassVar

from ...units import G_M_S2, RAD_PER_DEG
from .. import yost
from .faults import Device
from .physics import Kinematics


class YostEmulator(Device):
    """A 3-Space sensor (binary protocol 2.0) strapped to one segment.

    Answers the set-up commands the driver sends (0x50, 0x52, 0x55, 0x56, 0x5F, 0x60, 0xDD,
    0xDE, 0xE6, 0xED, 0x26, 0x27) and ignores packets with a bad checksum, as the firmware does.
    """

    ARGS: ClassVar[dict[int, int]] = {0x00: 0, 0x26: 0, 0x27: 0, 0x50: 8, 0x52: 12, 0x55: 0, 0x56: 0, 0x5F: 4, 0x60: 0,
            0xDD: 4, 0xDE: 0, 0xE6: 0, 0xED: 0, 0xE8: 0}

    def __init__(self, name: str, gait: Kinematics, *, serial_number: int, seed: int = 2,
                 noise_gyro_rad_s: float = 0.002, noise_accel_g: float = 0.002):
        super().__init__(seed)
        self.name = name
        self.seg, side = name.split("_")
        self.seg = "leg" if self.seg == "shank" else self.seg
        self.side = side
        self.gait = gait
        self.serial_number = serial_number
        self.noise = (noise_gyro_rad_s, noise_accel_g)
        # a cycled table of standard normal draws: random.gauss per value is too slow at 6 kHz
        self._normal = [self.rng.gauss(0.0, 1.0) for _ in range(6 * 1009)] + [0.0] * 6
        self._k = 0
        #: how the sensor sits on its segment: a mounting tilt in the sagittal plane and a gyro
        #: bias (both zero by default; a static tare measures them)
        self.mount_offset_deg = 0.0
        self.gyro_bias_rad_s = 0.0
        self.boot(0.0)

    def boot(self, now: float) -> None:
        """Power-on: not streaming, no header, default timing."""
        self.t0 = now
        self.ts_offset_us = 0
        self.header_bits = 0
        self.slots = (0xFF,) * 8
        self.interval_us = 0
        self.streaming = False
        self.next_us = 0
        self.inbuf = bytearray()
        self.stuck_values: tuple | None = None
        self.ignored = 0

    def _reply(self, start: int, cmd: int, data: bytes, now: float) -> bytes:
        if start == yost.START:
            return data
        ts = (int((now - self.t0) * 1e6) - self.ts_offset_us) & 0xFFFFFFFF
        return yost.HEADER.pack(0, ts, cmd, yost.checksum(data), len(data)) + data

    def _sample(self, now: float) -> tuple[float, ...]:
        th, om, ax, ay = self.gait.segment(self.seg, self.side, now - self.t0)
        phi = (th + self.mount_offset_deg) * RAD_PER_DEG
        om += self.gyro_bias_rad_s
        fx, fy = ax / G_M_S2, ay / G_M_S2 + 1.0  # specific force, g, world frame
        c, s = math.cos(phi), math.sin(phi)
        ng, na = self.noise
        z = self._normal
        k = self._k = (self._k + 6) % len(z)
        return (ng * z[k], ng * z[k + 1], om + ng * z[k + 2],
                fx * c + fy * s + na * z[k + 3], -fx * s + fy * c + na * z[k + 4], na * z[k + 5])

    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host; returns the replies."""
        if now < self.stall_until:
            return b""
        buf = self.inbuf
        buf += data
        out = bytearray()
        while buf:
            if buf[0] not in (yost.START, yost.START_WITH_HEADER):
                del buf[0]
                continue
            if len(buf) < 2:
                break
            cmd = buf[1]
            n = self.ARGS.get(cmd)
            if n is None:
                self.ignored += 1
                del buf[0]
                continue
            if len(buf) < 3 + n:
                break
            args = bytes(buf[2:2 + n])
            if yost.checksum(buf[1:2 + n]) != buf[2 + n]:
                self.ignored += 1  # silently ignored, as the firmware does
                del buf[0]
                continue
            start = buf[0]
            del buf[:3 + n]
            out += self._execute(start, cmd, args, now)
        return bytes(out)

    def _execute(self, start: int, cmd: int, args: bytes, now: float) -> bytes:
        data = self._answer(cmd, now)
        if data is None:
            data = b""
            self._configure(cmd, args, now)
        return self._reply(start, cmd, data, now)

    def _answer(self, cmd: int, now: float) -> bytes | None:
        """The data a read command returns (None: not a read command)."""
        if cmd == yost.GET_SERIAL_NUMBER:
            return struct.pack(">I", self.serial_number)
        if cmd == yost.GET_HARDWARE_VERSION_STRING:
            return b"TSS-EM-R2.0 emulated kneetune".ljust(32)
        if cmd == yost.GET_WIRED_RESPONSE_HEADER_BITFIELD:
            return struct.pack(">I", self.header_bits)
        if cmd == yost.GET_CORRECTED_GYRO_RATE:
            return struct.pack(">3f", *self._sample(now)[:3])
        if cmd == yost.GET_CORRECTED_ACCELEROMETER_VECTOR:
            return struct.pack(">3f", *self._sample(now)[3:])
        return None

    def _configure(self, cmd: int, args: bytes, now: float) -> None:
        """Apply a setting or streaming command (unknown ones are ignored, as by the firmware)."""
        if cmd == yost.SET_WIRED_RESPONSE_HEADER_BITFIELD:
            self.header_bits = struct.unpack(">I", args)[0]
        elif cmd == yost.SET_STREAMING_SLOTS:
            self.slots = tuple(args)
        elif cmd == yost.SET_STREAMING_TIMING:
            iv, _dur, delay = struct.unpack(">III", args)
            self.interval_us = max(iv, yost.MIN_INTERVAL_US) if iv else yost.MIN_INTERVAL_US
            self.delay_us = delay
        elif cmd == yost.START_STREAMING:
            self.streaming = True
            self.next_us = int((now - self.t0) * 1e6) + self.interval_us
        elif cmd == yost.STOP_STREAMING:
            self.streaming = False
        elif cmd == yost.UPDATE_CURRENT_TIMESTAMP:
            self.ts_offset_us = int((now - self.t0) * 1e6) - struct.unpack(">I", args)[0]

    def tick(self, now: float) -> bytes:
        """Streamed packets due by ``now``."""
        if not self.streaming or now < self.stall_until:
            return b""
        t_us = int((now - self.t0) * 1e6)
        if t_us < self.next_us:
            return b""
        self.next_us = max(self.next_us + self.interval_us, t_us - 2 * self.interval_us)
        if self.slots[:2] != yost.SLOTS[:2] or self.header_bits != yost.HEADER_BITS:
            return b""  # only the configuration the driver uses is emulated
        values = self._sample(now)
        if now < self.stuck_until:
            if self.stuck_values is None:
                self.stuck_values = values
            values = self.stuck_values
        else:
            self.stuck_values = None
        ts = t_us - self.ts_offset_us
        pkt = yost.stream_packet(ts, values[:3], values[3:])
        if self.wrong_length:
            self.wrong_length -= 1
            pkt = pkt[:7] + bytes((pkt[7] - 4,)) + pkt[8:-4]
        return self._emit(pkt, corrupt_at=yost.HEADER.size + 3)

    def state(self) -> dict:
        """Ground truth for tests."""
        return {"streaming": self.streaming, "sent": self.sent, "dropped": self.dropped,
                "ignored": self.ignored, "interval_us": self.interval_us,
                "pending_faults": self.pending_faults()}
