"""`AngelaaHardware`: the `Plant` over the knee board and the six 3-Space IMUs.

Each tick, `read` drains every port with a raw non-blocking ``os.read`` (pyserial only opens
and configures them), decodes the frames, and fills one preallocated `SensorFrame`; `write`
runs the low-level torque loop of Fig. 1 (a PI controller on the spring torque of the
series-elastic actuator, with feed-forward, a damping term, anti-windup and output limits)
and sends one COMMAND frame. Neither blocks or raises on bad data: corrupt frames are dropped
and counted (`stats`), and a silent or stale device shows up as an old ``knee_t_ns`` or
``imu_t_ns`` in the frame, on which `controller.law.safety` acts.

**One tick late by design.** A SAMPLE read in tick i left the board up to 1 ms earlier, and
the COMMAND written in tick i acts from the board's next cycle. The torque loop therefore
integrates only when a fresh SAMPLE arrived since its last update and otherwise holds its
output, and every COMMAND carries ``ack_seq``, the SAMPLE it answers, so the board and the
logs can measure the round trip.

**Lost ports** are reopened by a supervisor thread, never by the tick (`controller.hw.reconnect`).
After the board has been lost, the frame reports ``board_estop`` until a command carrying the
safety layer's ESTOP event has been seen, so torque resumes only after the operator resets the
e-stop.

The plant composes the parts: the board's link and its HELLO handshake (`controller.hw.board_link`),
the reconnect thread, and the checks and application of the IMUs' static tare (`controller.hw.tare`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

import serial

from ..errors import PlantError
from ..law.frames import Command, DriveMode, SensorFrame
from ..law.safety import Event
from ..sea import TorqueLoopPI
from ..units import DEG_PER_RAD, RAD_PER_DEG
from . import kneeboard as kb
from .board_link import BoardLink
from .estimation import GaitEvents, Inclination, StaticTare
from .profile import HardwareProfile
from .reconnect import Reconnector
from .tare import TARE_MAX_RATE_DEG_S, apply_static_tare
from .yost import YostSensor

_ESTOP_EVENT = int(Event.ESTOP)
_ESTOP_RESEND_NS = 50_000_000
# plain ints: IntFlag arithmetic runs Python code, too slow for the tick
_WATCHDOG_TRIPPED = int(kb.Status.WATCHDOG_TRIPPED)
_HW_ESTOP = int(kb.Status.HW_ESTOP)
_ESTOP_LATCHED = int(kb.Status.ESTOP_LATCHED)
_SAMPLE = int(kb.MsgType.SAMPLE)
_NACK = int(kb.MsgType.NACK)
_COMMAND = int(kb.MsgType.COMMAND)
_TORQUE = int(DriveMode.TORQUE)
_PASSIVE = int(DriveMode.PASSIVE_DAMPING)


class AngelaaHardware:
    """The ANGELAA knee (board + six IMUs) as a `controller.runtime.plant.Plant`.

    Also `controller.runtime.plant.Tareable` (`begin_tare`, `finish_tare`: the IMUs' static
    calibration) and `controller.runtime.plant.TorqueTracking` (`torque_tracking`).

    Parameters
    ----------
    profile : HardwareProfile
        Ports, calibration, actuator constants, torque-loop gains.
    supervise : bool
        Run the reconnect thread (`controller.hw.reconnect.Reconnector`: re-opens lost ports
        every ``profile.reconnect_period_s``).
    on_stop : callable or None
        Called once by the first `stop` (e.g. to end the emulators behind the ports).

    Notes
    -----
    Frame fields: ``knee_angle_deg`` from the 17-bit encoder (counts minus the calibration
    offset, times the direction, wrapped to +-180 deg); ``knee_velocity_deg_s`` from successive
    board samples over the board's own clock, low-passed (``profile.knee_velocity_tau_s``);
    ``knee_torque_nm = k (theta_m / N - theta_knee - spring offset)``; ``knee_t_ns`` and
    ``imu_t_ns``: host monotonic time the latest accepted sample of the board / of the
    *oldest* of the four IMUs the controller needs was read.
    """

    kind = "hardware"

    def __init__(self, profile: HardwareProfile, *, supervise: bool = True,
                 on_stop: Callable[[], None] | None = None) -> None:
        self.profile = profile
        self._on_stop = on_stop
        p = profile
        self._frame = SensorFrame()
        self._board = BoardLink(p.board_port, p.board_baud)
        side = p.prosthetic_side
        opp = "left" if side == "right" else "right"
        self._imu_names = list(p.imus)
        self._imus = [YostSensor(imp.port, imp.baud, imp.interval_us, serial_number=imp.serial_number,
                                 dead_s=p.imu_dead_s) for imp in p.imus.values()]
        idx = {n: i for i, n in enumerate(self._imu_names)}
        self._i_thigh = idx[f"thigh_{side}"]
        self._i_foot = idx[f"foot_{side}"]
        self._i_sthigh = idx[f"thigh_{opp}"]
        self._i_sshank = idx[f"shank_{opp}"]
        self._required = (self._i_thigh, self._i_foot, self._i_sthigh, self._i_sshank)
        self.filters = [Inclination(p.complementary_tau_s) for _ in self._imus]
        self._imu_last_ts = [-1] * len(self._imus)
        self.gait = GaitEvents()
        self.pi = TorqueLoopPI(p.torque_loop, p.actuator)
        # calibration, converted once
        cal = p.calibration
        self._knee_offset = cal.knee_offset_counts
        self._knee_dir = cal.knee_direction
        self._counts_rev = p.knee_counts_per_rev
        self._half_rev = self._counts_rev // 2
        self._deg_per_count = p.knee_deg_per_count
        self._motor_rad_per_count = p.motor_rad_per_count
        self._gear = p.actuator.gear_ratio
        self._k_spring = p.actuator.spring_stiffness_nm_rad
        self._spring_offset_rad = cal.spring_offset_deg * RAD_PER_DEG
        self._torque_limit_nm = p.actuator.torque_limit_nm
        self._vel_tau_s = p.knee_velocity_tau_s
        self._hold_ns = int(p.torque_hold_s * 1e9)
        self._tare: StaticTare | None = None
        self._reset_runtime()
        self._started = False
        self._reconnector: Reconnector | None = None
        if supervise:
            self._reconnector = Reconnector(self._board, self._imus, self._imu_last_ts, self._counts,
                                            self._forget_board_samples, period_s=p.reconnect_period_s,
                                            imu_dead_s=p.imu_dead_s)

    def _reset_runtime(self) -> None:
        self._seq_out = 0
        self._sample_seq = 0
        self._sample_t_us = -1
        self._sample_new = False
        self._status = 0
        self._motor_current_a = math.nan
        self._knee_deg_prev = math.nan
        self._vel_f = 0.0
        self._last_payload: tuple | None = None
        self._identical = 0
        self._estop_sent_ns = 0
        self._arm_sent_ns = 0
        self._needs_reset = False
        self._last_write_ns = 0
        self._tau_d_prev = math.nan
        self._tracking = [0.0, 0.0, 0, 0]  # sum of squared error, max |error|, samples, saturated
        self._counts = {"stale_samples": 0, "frozen_samples": 0, "write_drops": 0, "board_io_errors": 0,
                        "board_reconnects": 0, "board_nacks": 0, "watchdog_trips_seen": 0,
                        "estops_sent": 0, "arms_sent": 0, "reconnect_failures": 0, "samples": 0,
                        "torque_withheld": 0}

    # --- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Open and configure every port (blocking, seconds at most); raise PlantError if one fails."""
        if self._started:
            return
        p = self.profile
        try:
            for name, s in zip(self._imu_names, self._imus, strict=True):
                try:
                    s.configure()
                except (OSError, serial.SerialException) as exc:
                    raise PlantError(f"IMU {name} on {s.port}: cannot open ({exc}); check the profile's port") from None
            # the board last, so no backlog of SAMPLEs waits for the first tick
            hello = self._board.open_and_handshake()
            if hello[1] != p.knee_encoder_bits:
                raise PlantError(f"{p.board_port}: board reports a {hello[1]}-bit knee encoder, the "
                                 f"profile says {p.knee_encoder_bits}; fix knee_encoder_bits")
        except PlantError:
            self._close_all()
            raise
        self._started = True
        # a non-TORQUE command arms the board's watchdog state (docs/board-protocol.md)
        self._send_command(0, DriveMode.PASSIVE_DAMPING)
        if self._reconnector is not None:
            self._reconnector.start()

    def stop(self) -> None:
        """Ask the board for passive damping and close every port; idempotent."""
        on_stop, self._on_stop = self._on_stop, None
        try:
            self._stop_ports()
        finally:
            if on_stop is not None:
                on_stop()

    def _stop_ports(self) -> None:
        if not self._started:
            return
        self._started = False
        if self._reconnector is not None:
            self._reconnector.stop()
        self._send_command(0, DriveMode.PASSIVE_DAMPING)
        self._close_all()

    def _close_all(self) -> None:
        self._board.close()
        for s in self._imus:
            s.close()

    # --- the tick ----------------------------------------------------------------------------

    def read(self) -> SensorFrame:
        """Drain all ports and return the (preallocated) frame. Real-time: never blocks or raises."""
        now = time.monotonic_ns()
        f = self._frame
        f.t_ns = now
        # gait events are reported once, in the frame of the read that detected them (and stay
        # set through write, so the published record carries them)
        f.heel_strike = False
        f.toe_off = False
        self._read_board(now)
        self._read_imus(now)
        return f

    def _read_board(self, now: int) -> None:
        b = self._board
        if b.fd < 0:
            return
        if not b.feed():
            self._board_lost()
            return
        dec = b.decoder
        f = self._frame
        c = self._counts
        while (fr := dec.next()) is not None:
            msg_type, seq, t_us, payload = fr
            if msg_type == _SAMPLE:
                self._on_sample(seq, t_us, payload, now)
            elif msg_type == _NACK:
                c["board_nacks"] += 1
            elif msg_type == kb.MsgType.HELLO:
                b.hello = payload
        if self._needs_reset:
            f.board_estop = True

    def _on_sample(self, seq: int, t_us: int, payload: tuple, now: int) -> None:
        """One SAMPLE into the frame: knee angle, velocity and spring torque; stale or frozen ones dropped."""
        f = self._frame
        c = self._counts
        last = self._sample_t_us
        if last >= 0 and not 0 < ((t_us - last) & 0xFFFFFFFF) < 0x80000000:
            c["stale_samples"] += 1  # board clock did not advance
            return
        if payload == self._last_payload:
            self._identical += 1
            if self._identical >= 50:  # 50 ms bit-identical, ADC noise and all: frozen
                c["frozen_samples"] += 1
                return
        else:
            self._identical = 0
            self._last_payload = payload
        dt_s = 1e-3 if last < 0 else ((t_us - last) & 0xFFFFFFFF) * 1e-6
        self._sample_t_us = t_us
        self._sample_seq = seq
        knee_counts, motor_counts, current_ma, status = payload
        if status & _WATCHDOG_TRIPPED and not self._status & _WATCHDOG_TRIPPED:
            c["watchdog_trips_seen"] += 1
        self._status = status
        d = knee_counts - self._knee_offset
        d = (d + self._half_rev) % self._counts_rev - self._half_rev
        knee_deg = self._knee_dir * d * self._deg_per_count
        if self._knee_deg_prev == self._knee_deg_prev and dt_s < 0.05:
            raw = (knee_deg - self._knee_deg_prev) / dt_s
            self._vel_f += (dt_s / (self._vel_tau_s + dt_s)) * (raw - self._vel_f)
        else:
            self._vel_f = 0.0
        self._knee_deg_prev = knee_deg
        theta_m = motor_counts * self._motor_rad_per_count
        defl = theta_m / self._gear - knee_deg / DEG_PER_RAD - self._spring_offset_rad
        f.knee_angle_deg = knee_deg
        f.knee_velocity_deg_s = self._vel_f
        f.knee_torque_nm = self._k_spring * defl
        f.knee_t_ns = now
        f.board_estop = bool(status & _HW_ESTOP) or self._needs_reset
        self._motor_current_a = current_ma * 1e-3
        self._sample_new = True
        c["samples"] += 1

    def _board_lost(self) -> None:
        self._counts["board_io_errors"] += 1
        self._board.fd = -1  # the supervisor closes and reopens it
        self._needs_reset = True
        self._frame.board_estop = True
        self.pi.reset()

    def _read_imus(self, now: int) -> None:
        imus = self._imus
        filters = self.filters
        f = self._frame
        for i in range(len(imus)):
            s = imus[i]
            if s.poll(now) == 0:
                continue
            ts = s.timestamp_us
            last = self._imu_last_ts[i]
            dt_s = 1e-3 if last < 0 else (ts - last) * 1e-6
            self._imu_last_ts[i] = ts
            g = s.gyro_rad_s
            a = s.accel_g
            filters[i].update(g[2], a[0], a[1], dt_s)
            tare = self._tare
            if tare is not None:
                tare.add(self._imu_names[i], g[2], a[0], a[1])
            if i == self._i_foot:
                self.gait.update(g[2] - filters[i].gyro_bias_rad_s, dt_s)
                f.heel_strike = f.heel_strike or self.gait.heel_strike
                f.toe_off = f.toe_off or self.gait.toe_off
        t_oldest = now
        for i in self._required:
            t = imus[i].t_ns
            if t < t_oldest:
                t_oldest = t
        f.imu_t_ns = t_oldest
        th = filters[self._i_thigh]
        f.thigh_angle_deg = th.angle_deg
        f.thigh_velocity_deg_s = th.velocity_deg_s
        st = filters[self._i_sthigh]
        f.sound_thigh_angle_deg = st.angle_deg
        f.sound_thigh_velocity_deg_s = st.velocity_deg_s
        ss = filters[self._i_sshank]
        f.sound_shank_angle_deg = ss.angle_deg
        f.sound_shank_velocity_deg_s = ss.velocity_deg_s

    def write(self, command: Command) -> None:
        """Run the torque loop and send one COMMAND. Real-time: never blocks or raises."""
        now = time.monotonic_ns()
        f = self._frame
        status = self._status
        if command.events & _ESTOP_EVENT:
            self._needs_reset = False  # the safety layer has latched: reset is the operator's
            since = now - self._estop_sent_ns
            if since > _ESTOP_RESEND_NS or (since > 2_000_000 and not status & _ESTOP_LATCHED):
                self._send(kb.MsgType.ESTOP, 1)
                self._estop_sent_ns = now
                self._counts["estops_sent"] += 1
        elif status & _ESTOP_LATCHED and now - self._arm_sent_ns > _ESTOP_RESEND_NS:
            self._send(kb.MsgType.ARM, kb.ARM_KEY)  # the operator has reset the e-stop
            self._arm_sent_ns = now
            self._counts["arms_sent"] += 1
        mode: int = command.mode
        if mode == _TORQUE and (self._needs_reset or status & _WATCHDOG_TRIPPED
                                         or command.events & _ESTOP_EVENT):
            mode = _PASSIVE  # acknowledges a trip; TORQUE resumes next tick
        elif mode == _TORQUE and now - f.knee_t_ns > self._hold_ns:
            # no fresh sample: torque control on a stale measurement is not done, whatever the
            # caller asks (the safety layer normally gets there first)
            mode = _PASSIVE
            self._counts["torque_withheld"] += 1
        current_a = 0.0
        if mode == _TORQUE:
            tau_d = command.knee_torque_nm
            lim = self._torque_limit_nm
            tau_d = lim if tau_d > lim else -lim if tau_d < -lim else tau_d
            if self._sample_new:
                dt_s = (now - self._last_write_ns) * 1e-9 if self._last_write_ns else 1e-3
                tau = f.knee_torque_nm
                current_a = self.pi.update(tau_d, tau, min(dt_s, 0.01))
                self._sample_new = False
                prev = self._tau_d_prev
                tr = self._tracking
                if prev == prev and (status >> 12) & 3 == _TORQUE:
                    # only while the board applies torque; against the previous demand, which
                    # this sample answers
                    e = prev - tau
                    tr[0] += e * e
                    tr[1] = max(tr[1], abs(e))
                    tr[2] += 1
                    if self.pi.saturated:
                        tr[3] += 1
                self._tau_d_prev = tau_d
            else:
                current_a = self.pi.output_a  # no fresh sample this tick: hold
            self._last_write_ns = now
        else:
            self.pi.reset()
            self._last_write_ns = 0
            self._tau_d_prev = math.nan
        self._send_command(current_a, mode)

    def _send_command(self, current_a: float, mode: int) -> None:
        ma = round(current_a * 1000.0) if current_a == current_a else 0
        ma = 32767 if ma > 32767 else -32767 if ma < -32767 else ma
        self._send(_COMMAND, ma, int(mode), 0, self._sample_seq)

    def _send(self, msg_type: int, *payload: int) -> None:
        fd = self._board.fd
        if fd < 0:
            return
        pkt = kb.encode_frame(msg_type, self._seq_out, (time.monotonic_ns() // 1000), *payload)
        self._seq_out = (self._seq_out + 1) & 0xFFFF
        try:
            n = os.write(fd, pkt)
            if n != len(pkt):
                self._counts["write_drops"] += 1  # the board resynchronises at the next 0x00
        except BlockingIOError:
            self._counts["write_drops"] += 1
        except OSError:
            self._board_lost()

    # --- outside the tick --------------------------------------------------------------------

    def _forget_board_samples(self) -> None:
        """Drop what is remembered of the board's samples, before the link is reopened."""
        self._sample_t_us = -1
        self._knee_deg_prev = math.nan
        self._last_payload = None

    def estop(self, reason: int = 1) -> None:
        """Send an ESTOP frame now (the board latches passive damping until ARM)."""
        self._send(kb.MsgType.ESTOP, reason)
        self._counts["estops_sent"] += 1

    def begin_tare(self) -> None:
        """Start collecting a static calibration; the subject stands still and upright."""
        self._tare = StaticTare()

    def finish_tare(self, known_angle_deg: dict[str, float] | None = None,
                    min_samples: int = 100, max_rate_deg_s: float = TARE_MAX_RATE_DEG_S) -> dict[str, dict]:
        """Apply the static calibration collected since `begin_tare`, all segments or none.

        Bounded (a few dozen float operations per IMU): the controller loop calls it in the
        idle phase of a tick, so it never races the tick's use of the filters.

        Parameters
        ----------
        known_angle_deg : dict of IMU position -> deg, optional
            Absolute segment angles of the tare posture (default: thighs and shanks vertical,
            90 deg; feet are not tared unless given).
        min_samples : int
            Samples each tared segment needs.
        max_rate_deg_s : float
            A segment whose gyro departed further than this from its mean moved: refused.

        Returns
        -------
        dict of IMU position -> {gyro_bias_rad_s, angle_offset_deg, samples}

        Raises
        ------
        PlantError
            No tare was begun, an IMU sent too few samples, or the leg moved; nothing changed.
        """
        tare, self._tare = self._tare, None
        return apply_static_tare(tare, dict(zip(self._imu_names, self.filters, strict=True)), known_angle_deg,
                                 min_samples, max_rate_deg_s)

    def torque_tracking(self, reset: bool = False) -> dict:
        """Torque tracking error of the SEA loop over the TORQUE-mode ticks so far.

        The error of each fresh sample is taken against the demand of the previous tick
        (the sample predates the current one), Nm, over the samples in which the board
        reports torque mode in effect (not after a watchdog trip or an e-stop).

        Returns
        -------
        dict with ``rms_nm``, ``max_abs_nm``, ``samples``, ``saturated`` (samples with the
        current at its limit: the demand was beyond the actuator).
        """
        sq, mx, n, sat = self._tracking
        if reset:
            self._tracking = [0.0, 0.0, 0, 0]
        return {"rms_nm": math.sqrt(sq / n) if n else math.nan, "max_abs_nm": mx if n else math.nan,
                "samples": n, "saturated": sat}

    def stats(self) -> dict:
        """Counters: corrupt and dropped frames, stale samples, reconnects (allocates)."""
        d = self._board.decoder
        out: dict[str, Any] = dict(self._counts)
        out.update({"board_frames": d.frames, "board_corrupt": d.corrupt, "board_bad_crc": d.bad_crc,
                    "board_bad_length": d.bad_length, "board_bad_cobs": d.bad_cobs,
                    "board_bad_type": d.bad_type, "board_overflow": d.overflow,
                    "board_seq_gaps": d.seq_gaps, "board_status": self._status,
                    "board_mode": (self._status >> 12) & 0x3, "board_connected": self._board.fd >= 0,
                    "needs_estop_reset": self._needs_reset,
                    "torque_loop_saturated": self.pi.saturated})
        out["imus"] = {n: s.stats() | {"health": s.health(time.monotonic_ns())}
                       for n, s in zip(self._imu_names, self._imus, strict=True)}
        return out
