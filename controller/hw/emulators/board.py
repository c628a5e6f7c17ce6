"""The emulated knee board (docs/board-protocol.md): encoders, drive, watchdog, on the SEA."""

from __future__ import annotations

import struct

from ...sea import SeriesElasticActuator
from ...units import RAD_PER_DEG
from .. import kneeboard as kb
from ..profile import HardwareProfile
from .faults import Device
from .physics import Kinematics, TorqueDriven


class KneeBoardEmulator(Device):
    """The bridge board: knee encoder, motor encoder, drive, watchdog (docs/board-protocol.md).

    Parameters
    ----------
    profile : HardwareProfile
        Encoder resolution, calibration offsets and actuator constants to emulate.
    gait : Kinematics
        Source of the knee motion (the joint side of the spring); a `TorqueDriven` one is driven
        by the actuator's spring torque.
    passive_damping_a_per_rad_s : float
        Drive current per motor speed in passive damping (shorted windings), A s/rad.
    """

    def __init__(self, profile: HardwareProfile, gait: Kinematics, *, seed: int = 1,
                 passive_damping_a_per_rad_s: float = 0.01, hw_estop: bool = False):
        super().__init__(seed)
        self.p = profile
        self.gait = gait
        self._driven = gait if isinstance(gait, TorqueDriven) else None
        self.side = profile.prosthetic_side
        self.sea = SeriesElasticActuator(profile.actuator)
        self.b_pd = passive_damping_a_per_rad_s
        self.decoder = kb.FrameDecoder(accept=frozenset({kb.MsgType.COMMAND, kb.MsgType.ESTOP,
                                                         kb.MsgType.ARM, kb.MsgType.HELLO_REQUEST}))
        self.hw_estop = hw_estop
        #: the protocol's 10 ms; tests of other things may lengthen it on a busy machine
        self.watchdog_us = kb.WATCHDOG_US
        self.boot(0.0)

    def boot(self, now: float) -> None:
        """Power-on state: passive damping, watchdog tripped until a non-TORQUE COMMAND."""
        self.t0 = now
        self.seq = 0
        self.next_sample_us = 0
        self.last_sim_us = 0
        self.mode = 1  # passive damping
        self.setpoint_ma = 0
        self.last_cmd_us = -10 * kb.WATCHDOG_US
        self.tripped = True
        self.estop_latched = False
        self.reset_flag = True
        self.commands = 0
        self.watchdog_trips = 0
        self.ack_seq = 0
        self.decoder.reset()
        self.stuck_sample: tuple | None = None
        self.pending = bytearray()
        kd, _ = self.gait.knee(self.side, 0.0)
        self.sea.reset(kd * RAD_PER_DEG)
        self.true_torque_nm = 0.0
        self.knee_deg = kd
        self.pending += self._hello()

    def _hello(self) -> bytes:
        return self._frame(kb.MsgType.HELLO, 0x0100, self.p.knee_encoder_bits, kb.PROTOCOL_VERSION,
                           0x0A0E1AA0, 0)

    def _frame(self, msg_type: int, *payload: int) -> bytes:
        pkt = kb.encode_frame(msg_type, self.seq, self.last_sim_us, *payload)
        self.seq = (self.seq + 1) & 0xFFFF
        return pkt

    def effective_mode(self) -> int:
        """The drive mode actually applied (0 off, 1 passive damping, 2 torque)."""
        if self.hw_estop or self.estop_latched or self.tripped:
            return 1
        return self.mode

    def feed(self, data: bytes, now: float) -> None:
        """Bytes from the host."""
        if now < self.stall_until:
            return
        dec = self.decoder
        dec.feed(data)
        before = dec.corrupt
        t_us = int((now - self.t0) * 1e6)
        while True:
            fr = dec.next()
            if fr is None:
                break
            msg_type, seq, _t, payload = fr
            if msg_type == kb.MsgType.COMMAND:
                self._command(seq, payload, t_us)
            elif msg_type == kb.MsgType.ESTOP:
                self.estop_latched = True
            elif msg_type == kb.MsgType.ARM:
                if payload[0] == kb.ARM_KEY and self.estop_latched:
                    self.estop_latched = False
                    self.tripped = True  # needs a non-TORQUE COMMAND before TORQUE again
            elif msg_type == kb.MsgType.HELLO_REQUEST:
                self.reset_flag = False
                self.pending += self._hello()
        if dec.corrupt != before:
            code, seq = dec.last_error
            self.pending += self._frame(kb.MsgType.NACK, max(seq, 0), code)

    def _command(self, seq: int, payload: tuple, t_us: int) -> None:
        ma, mode, _flags, ack = payload
        if mode > 2:
            self.pending += self._frame(kb.MsgType.NACK, seq, kb.Nack.BAD_VALUE)
            return
        self.commands += 1
        self.last_cmd_us = t_us
        self.setpoint_ma = ma
        self.mode = mode
        self.ack_seq = ack
        if mode != 2:
            self.tripped = False  # the host has seen the trip: TORQUE allowed again

    def _drive_current_a(self, mode: int) -> float:
        if mode == 2:
            return self.setpoint_ma * 1e-3
        if mode == 1:
            return -self.b_pd * self.sea.omega_m_rad_s  # shorted windings: a damper
        return 0.0

    def advance(self, now: float) -> None:
        """Advance the watchdog and the physics to ``now`` (also while the port is unplugged:
        a board on its own power keeps running, and so does the leg)."""
        t_us = int((now - self.t0) * 1e6)
        if t_us - self.last_cmd_us > self.watchdog_us and not self.tripped:
            self.tripped = True
            self.watchdog_trips += 1
        mode = self.effective_mode()
        g = self._driven
        if g is not None:
            # a simulated leg behind the joint: the spring torque drives it
            h = g.DT_S / g.SUB_STEPS
            for _ in range(g.due(now)):
                th0, w0 = g.knee_rad, g.knee_rad_s
                tau = 0.0
                for j in range(1, g.SUB_STEPS + 1):
                    theta_j = th0 + w0 * (j * h)
                    self.sea.step(h, self._drive_current_a(mode), theta_j)
                    tau += self.sea.spring_torque_nm(theta_j)
                g.step(tau / g.SUB_STEPS)
            self.knee_deg = g.knee_deg
            self.true_torque_nm = self.sea.spring_torque_nm(g.knee_rad)
        else:
            # a prescribed joint: physics in sub-steps of <= 250 us, at most 5 ms per call
            t_sim = max(self.last_sim_us, t_us - 5000)
            while t_sim < t_us:
                h_us = min(250, t_us - t_sim)
                t_sim += h_us
                kd, _ = self.gait.knee(self.side, t_sim * 1e-6)
                self.sea.step(h_us * 1e-6, self._drive_current_a(mode), kd * RAD_PER_DEG)
                self.knee_deg = kd
            self.true_torque_nm = self.sea.spring_torque_nm(self.knee_deg * RAD_PER_DEG)
        self.last_sim_us = t_us

    def tick(self, now: float) -> bytes:
        """Advance physics to ``now`` and return the bytes to send."""
        self.advance(now)
        t_us = self.last_sim_us
        out = bytes(self.pending)
        self.pending.clear()
        if now < self.stall_until:
            return b""
        if t_us < self.next_sample_us:
            return out
        self.next_sample_us = max(self.next_sample_us + kb.SAMPLE_PERIOD_US, t_us - 2 * kb.SAMPLE_PERIOD_US)
        return out + self._sample(now)

    def _sample(self, now: float) -> bytes:
        p = self.p
        cal = p.calibration
        counts = round(cal.knee_offset_counts + cal.knee_direction * self.knee_deg / p.knee_deg_per_count)
        counts = (counts + self.rng.choice((-1, 0, 0, 1))) % p.knee_counts_per_rev  # 1 LSB jitter
        # the motor encoder carries the calibration offset of the spring
        theta_m = self.sea.theta_m_rad + cal.spring_offset_deg * RAD_PER_DEG * p.actuator.gear_ratio
        motor_counts = round(theta_m / p.motor_rad_per_count)
        motor_counts = (motor_counts + (1 << 31)) % (1 << 32) - (1 << 31)
        status = (self.effective_mode() << 12)
        if self.tripped:
            status |= kb.Status.WATCHDOG_TRIPPED
        if self.effective_mode() == 2:
            status |= kb.Status.DRIVE_ENABLED
        if self.hw_estop:
            status |= kb.Status.HW_ESTOP
        if self.estop_latched:
            status |= kb.Status.ESTOP_LATCHED
        if self.reset_flag:
            status |= kb.Status.RESET
        current_ma = round(self.sea.current_a * 1000 + self.rng.gauss(0.0, 5.0))  # ADC noise
        values = (counts, motor_counts, current_ma, int(status))
        if now < self.stuck_until:
            if self.stuck_sample is None:
                self.stuck_sample = values
            values = self.stuck_sample
        else:
            self.stuck_sample = None
        if self.wrong_length:
            self.wrong_length -= 1
            body = struct.pack("<BHI", kb.MsgType.SAMPLE, self.seq, self.last_sim_us) \
                + kb.PAYLOAD[kb.MsgType.SAMPLE].pack(*values) + b"\x00"
            pkt = kb.cobs_encode(body + struct.pack("<H", kb.crc16(body))) + b"\x00"
            self.seq = (self.seq + 1) & 0xFFFF
        else:
            pkt = self._frame(kb.MsgType.SAMPLE, *values)
        return self._emit(pkt, corrupt_at=5)

    def state(self) -> dict:
        """Ground truth for tests."""
        return {"mode": self.effective_mode(), "commanded_mode": self.mode, "tripped": self.tripped,
                "watchdog_trips": self.watchdog_trips, "estop_latched": self.estop_latched,
                "commands": self.commands, "true_torque_nm": self.true_torque_nm,
                "knee_deg": self.knee_deg, "current_a": self.sea.current_a,
                "corrupt_from_host": self.decoder.corrupt, "sent": self.sent, "dropped": self.dropped,
                "pending_faults": self.pending_faults(),
                **(self._driven.truth() if self._driven is not None else {})}
