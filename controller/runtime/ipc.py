"""Telemetry ring and command mailbox between the 1 kHz controller and everyone else.

One shared-memory segment holds, in this order:

* a **header** of int64 words: layout check, ring geometry, the write counter, the
  controller's life-cycle state and its cumulative timing counters;
* the **mailbox**: one request area (server -> controller) and one reply area
  (controller -> server), each published by an int64 sequence word;
* the **config area**: the controller's applied configuration as JSON, under a seqlock;
* the **ring**: ``n_slots`` fixed-size slots, one record per executed tick (`FIELDS`), each
  behind its own seqlock word.

Only the controller writes the ring, the counters and the config area; only one client at a
time writes a request. Nobody ever waits for anybody: the writer never looks at readers, a
reader that falls more than ``n_slots`` behind loses the oldest records and is told how many.

Counter and sequence words are written through int64 numpy views: an aligned 8-byte store is
atomic, whereas ``struct.pack_into`` zero-fills its target first, so a
reader on another core can see a transient 0 (docs/realtime.md). Payloads use
``pack_into``; the seqlock covers them.

Seqlock of ring slot ``n % n_slots`` carrying record ``n`` (0-based): the writer stores
``2n + 1`` (odd: being written), the payload, then ``2n + 2``, then the write counter
``n + 1``. A reader keeps a record only if the slot's word reads ``2n + 2`` both before and
after it copied the payload.

Linux only (``/dev/shm``), as is the controller's real-time set-up. The seqlock relies on the
store order of x86-64 (TSO): Python emits no memory barriers, so on a weakly ordered CPU
(aarch64) a reader could in principle accept a record whose payload stores became visible
after its sequence word.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import mmap
import os
import secrets
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from multiprocessing import shared_memory
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import CommandRefused, KneetuneError

if TYPE_CHECKING:   # the server imports this module: it need not load the control law
    from ..law.frames import Command, SensorFrame

#: A JSON object as it crosses the segment (commands, replies, the published configuration).
JsonObject = dict[str, Any]

# (name, struct code, unit/meaning). Defined once: the writer's struct format, the readers'
# numpy dtype and the dashboard's field list all come from here.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("tick", "q", "index on the absolute 1 ms schedule; a gap is a missed deadline"),
    ("t_ns", "q", "monotonic time of the sensor frame, ns"),
    ("gait_state", "q", "FSM state 1-4 after this tick"),
    ("mode", "q", "DriveMode requested from the actuator"),
    ("safety_events", "q", "controller.law.safety.Event flags raised this tick"),
    ("gait_events", "q", "bit 0 heel strike, bit 1 toe off (prosthetic side)"),
    ("flags", "q", "Flag bits: e-stop latched, HuMRAC on, trial running, NeurImp"),
    ("schedule_version", "q", "version of the gain schedule in force"),
    ("trial_id", "q", "id of the running trial, 0 when none"),
    ("knee_angle_deg", "d", "prosthetic knee angle, flexion positive, deg"),
    ("knee_velocity_deg_s", "d", "prosthetic knee velocity, deg/s"),
    ("reference_knee_angle_deg", "d", "reference knee angle (theta_phys or CLME), deg"),
    ("reference_knee_velocity_deg_s", "d", "reference knee velocity, deg/s"),
    ("tau_impedance_nm", "d", "impedance moment (eq. 1 or 2), Nm"),
    ("tau_adaptive_nm", "d", "adaptive moment tau_a (eq. 9), Nm"),
    ("knee_torque_nm", "d", "commanded knee torque after the safety layer, Nm"),
    ("knee_torque_measured_nm", "d", "measured knee torque, Nm (NaN if not measured)"),
    ("thigh_angle_deg", "d", "prosthetic-side thigh, absolute, deg"),
    ("sound_thigh_angle_deg", "d", "sound-leg thigh, absolute, deg"),
    ("sound_shank_angle_deg", "d", "sound-leg shank, absolute, deg"),
    ("sound_thigh_velocity_deg_s", "d", "sound-leg thigh velocity, deg/s"),
    ("sound_shank_velocity_deg_s", "d", "sound-leg shank velocity, deg/s"),
    ("lateness_ns", "q", "wake-up time minus the tick's deadline, ns"),
    ("period_ns", "q", "time since the previous executed tick's wake-up, ns"),
    ("compute_ns", "q", "read + step + write of this tick, ns"),
    ("overruns", "q", "missed deadlines since start (cumulative)"),
    ("falls", "q", "falls of the simulated patient since the plant started (cumulative; 0 on hardware)"),
    ("fallen", "q", "1 while the simulated patient is down after a fall, else 0"),
    ("contacts", "q", "ground contacts, controller.law.frames.Contact bits; -1 not sensed"),
    ("hip_height_m", "d", "hip joint above the ground, m (NaN: not measured)"),
    ("trunk_angle_deg", "d", "trunk (HAT), absolute, upright 90, forward lean < 90, deg (NaN: not measured)"),
    ("foot_angle_deg", "d", "prosthetic foot heel to toe, absolute, flat 0, deg (NaN: not measured)"),
    ("sound_foot_angle_deg", "d", "sound foot heel to toe, absolute, flat 0, deg (NaN: not measured)"),
)

FIELD_NAMES = tuple(f[0] for f in FIELDS)
_PAYLOAD_FMT = "<" + "".join(f[1] for f in FIELDS)
_PAYLOAD_BYTES = struct.calcsize(_PAYLOAD_FMT)
#: Bytes per ring slot: the seqlock word and the payload, padded to whole cache lines.
SLOT_BYTES = ((8 + _PAYLOAD_BYTES + 63) // 64) * 64
RECORD_DTYPE = np.dtype({
    "names": ["seq", *FIELD_NAMES],
    "formats": ["<i8"] + ["<i8" if f[1] == "q" else "<f8" for f in FIELDS],
    "offsets": [0] + [8 + 8 * i for i in range(len(FIELDS))],
    "itemsize": SLOT_BYTES,
})
LAYOUT_HASH = zlib.crc32(_PAYLOAD_FMT.encode() + ",".join(FIELD_NAMES).encode())
MAGIC = 0x4B4E4545_54554E45  # "KNEETUNE"

#: Default ring capacity: 32768 ticks = 32.8 s at 1 kHz.
DEFAULT_SLOTS = 1 << 15


class Flag(IntFlag):
    """Bits of the ``flags`` field."""

    ESTOP = 1
    HUMRAC = 2
    TRIAL = 4
    NEURIMP = 8


class GaitEvent(IntFlag):
    """Bits of the ``gait_events`` field."""

    HEEL_STRIKE = 1
    TOE_OFF = 2


class Lifecycle(IntEnum):
    """Life cycle of the controller process as published in the header."""

    CREATED = 0      # segment exists, no controller attached yet
    STARTING = 1     # plant starting, kernels warming
    RUNNING = 2      # the loop runs
    STOPPED = 3      # stopped on request (clean)
    FAILED = 4       # the controller reported an error and exited
    DIED = 5         # the supervisor saw the process end without a clean stop


class H:
    """Word indices of the int64 header."""

    MAGIC = 0
    LAYOUT = 1
    N_SLOTS = 2
    SLOT_BYTES = 3
    RING_OFFSET = 4
    WRITE_COUNT = 5
    STATE = 6
    WRITER_PID = 7
    EXIT_CODE = 8
    PLANT = 9           # 0 sim, 1 hardware
    RT_FLAGS = 10       # RtFlag bits
    TICKS = 11          # executed ticks
    OVERRUNS = 12       # missed deadlines
    LATE_250US = 13     # ticks woken > 250 us after their deadline
    LATE_1MS = 14       # ticks woken > 1 ms after their deadline
    MAX_LATENESS_NS = 15
    MAX_COMPUTE_NS = 16
    T_START_NS = 17     # deadline of tick 0
    PERIOD_NS = 18
    HEARTBEAT_NS = 19   # wake-up time of the latest tick
    CMD_MAX_NS = 20     # longest command handling (idle phase), ns
    GAIT_SINCE_TICK = 21  # tick of the first record of the current gait state
    GAIT_PEAK_MDEG = 22   # highest knee angle since, millidegrees
    GAIT_LOW_MDEG = 23    # lowest knee angle since, millidegrees
    REQ_SEQ = 32
    REQ_LEN = 33
    REP_SEQ = 34
    REP_LEN = 35
    CFG_SEQ = 36
    CFG_LEN = 37
    ERROR_LEN = 38
    N_WORDS = 64


class RtFlag(IntFlag):
    """Bits of the ``RT_FLAGS`` header word."""

    FIFO = 1
    PINNED = 2
    MLOCKED = 4


_HEEL_STRIKE = int(GaitEvent.HEEL_STRIKE)
_TOE_OFF = int(GaitEvent.TOE_OFF)
#: `H.GAIT_PEAK_MDEG` / `H.GAIT_LOW_MDEG` before the state saw a finite knee angle
_NO_MDEG = -(2**62)

PLANT_CODES = {"sim": 0, "hardware": 1}
PLANT_NAMES = {v: k for k, v in PLANT_CODES.items()}

_HEADER_BYTES = H.N_WORDS * 8
REQ_BYTES = 64 * 1024
REP_BYTES = 8 * 1024
CFG_BYTES = 64 * 1024
ERROR_BYTES = 4 * 1024
_REQ_OFF = _HEADER_BYTES
_REP_OFF = _REQ_OFF + REQ_BYTES
_CFG_OFF = _REP_OFF + REP_BYTES
_ERR_OFF = _CFG_OFF + CFG_BYTES
_RING_OFF = _ERR_OFF + ERROR_BYTES


class IpcError(KneetuneError):
    """The shared-memory segment is missing, foreign or of another layout."""


def segment_bytes(n_slots: int) -> int:
    """Total size of a segment with ``n_slots`` ring slots, bytes."""
    return _RING_OFF + n_slots * SLOT_BYTES


class Segment:
    """A mapped kneetune segment (created by its owner, attached by everyone else).

    Attributes
    ----------
    name : str
        Name under ``/dev/shm``.
    n_slots : int
    """

    def __init__(self, name: str, mm: mmap.mmap | None, owner: shared_memory.SharedMemory | None):
        self.name = name
        self._mm = mm
        self._owner = owner
        if owner is not None:
            buf = owner.buf
        elif mm is not None:
            buf = memoryview(mm)
        else:
            raise ValueError("a segment is mapped by its owner or from a file")
        self._buf: memoryview | None = buf
        self._header: npt.NDArray[np.int64] | None = np.ndarray((H.N_WORDS,), np.int64, buffer=buf, offset=0)
        self.n_slots = int(self.header[H.N_SLOTS])

    @property
    def buf(self) -> memoryview:
        """The whole mapping; IpcError once `close` d."""
        if self._buf is None:
            raise IpcError(f"segment {self.name!r} is closed")
        return self._buf

    @property
    def header(self) -> npt.NDArray[np.int64]:
        """int64 view of the header words (`H`); IpcError once `close` d."""
        if self._header is None:
            raise IpcError(f"segment {self.name!r} is closed")
        return self._header

    @property
    def closed(self) -> bool:
        """`close` was called."""
        return self._header is None

    @classmethod
    def create(cls, n_slots: int = DEFAULT_SLOTS, name: str | None = None) -> Segment:
        """Create and initialise a new segment; the caller owns it and must `unlink` it.

        The multiprocessing resource tracker also knows it, so the segment is removed even if
        the owner is killed before it can clean up.
        """
        if n_slots < 2 or n_slots & (n_slots - 1):
            raise ValueError(f"n_slots must be a power of two >= 2, got {n_slots}")
        name = name or f"kneetune-{os.getpid()}-{secrets.token_hex(3)}"
        shm = shared_memory.SharedMemory(name=name, create=True, size=segment_bytes(n_slots))
        hdr = np.ndarray((H.N_WORDS,), np.int64, buffer=shm.buf, offset=0)
        hdr[:] = 0
        hdr[H.LAYOUT] = LAYOUT_HASH
        hdr[H.N_SLOTS] = n_slots
        hdr[H.SLOT_BYTES] = SLOT_BYTES
        hdr[H.RING_OFFSET] = _RING_OFF
        hdr[H.MAGIC] = MAGIC   # last: a segment with the magic set is fully initialised
        del hdr
        return cls(name, None, shm)

    @classmethod
    def attach(cls, name: str) -> Segment:
        """Map an existing segment by name (without registering it with a resource tracker)."""
        path = os.path.join("/dev/shm", name.lstrip("/"))
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            raise IpcError(f"no shared-memory segment {name!r}: is `kneetune serve` running?") from None
        try:
            size = os.fstat(fd).st_size
            if size < _RING_OFF:
                raise IpcError(f"segment {name!r} is too small to be a kneetune segment")
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        seg = cls(name, mm, None)
        hdr = seg.header
        if int(hdr[H.MAGIC]) != MAGIC or int(hdr[H.LAYOUT]) != LAYOUT_HASH:
            seg.close()
            raise IpcError(f"segment {name!r} has another layout: restart `kneetune serve` "
                           "with this version of kneetune")
        if size < segment_bytes(seg.n_slots):
            seg.close()
            raise IpcError(f"segment {name!r} is truncated")
        return seg

    def ring(self) -> npt.NDArray[np.void]:
        """The ring as a structured array view (`RECORD_DTYPE`, shape (n_slots,))."""
        return np.ndarray((self.n_slots,), RECORD_DTYPE, buffer=self.buf, offset=_RING_OFF)

    # Segment-level status, used by the supervisor and the server (not the tick).
    def set_state(self, state: Lifecycle, exit_code: int | None = None) -> None:
        """Publish the controller's life-cycle state (and exit code)."""
        if exit_code is not None:
            self.header[H.EXIT_CODE] = exit_code
        self.header[H.STATE] = int(state)

    def state(self) -> Lifecycle:
        """The controller's life-cycle state."""
        return Lifecycle(int(self.header[H.STATE]))

    def set_error(self, text: str) -> None:
        """Leave a one-line reason for a failed start or stop (read by the supervisor)."""
        data = text.encode()[:ERROR_BYTES]
        self.buf[_ERR_OFF:_ERR_OFF + len(data)] = data
        self.header[H.ERROR_LEN] = len(data)

    def error(self) -> str:
        """The reason left by `set_error` ('' if none)."""
        n = int(self.header[H.ERROR_LEN])
        return bytes(self.buf[_ERR_OFF:_ERR_OFF + n]).decode(errors="replace")

    def close(self) -> None:
        """Unmap (the segment stays for the others); left to process exit while views remain."""
        self._header = None
        buf, self._buf = self._buf, None
        try:
            if self._owner is not None:
                self._owner.close()
            elif buf is not None and self._mm is not None:
                buf.release()
                self._mm.close()
        except BufferError:
            pass  # numpy views still point into the mapping; it goes when they do

    def unlink(self) -> None:
        """Remove the segment's name (owner only); mappings stay valid until closed."""
        if self._owner is None:
            raise IpcError("only the creator of a segment may unlink it")
        self._owner.unlink()


class RingWriter:
    """The controller's side: publishes one record per tick, counters, config, replies.

    Real-time: `publish` and `publish_counters` allocate nothing but the ints and floats they
    are given (and one int when the knee reaches a new extreme of its gait state), take no lock
    and never wait.
    """

    def __init__(self, seg: Segment) -> None:
        self._seg = seg
        self._buf = seg.buf
        self._hdr = seg.header
        self._mask = seg.n_slots - 1
        self._seq = np.ndarray((seg.n_slots,), np.int64, buffer=seg.buf, offset=_RING_OFF,
                               strides=(SLOT_BYTES,))
        self._pack = struct.Struct(_PAYLOAD_FMT).pack_into
        self._n = int(self._hdr[H.WRITE_COUNT])   # continue after a previous writer
        self._gait, self._peak, self._low = -1, -math.inf, math.inf

    @property
    def count(self) -> int:
        """Records published so far."""
        return self._n

    def publish(self, tick: int, frame: SensorFrame, cmd: Command, flags: int, version: int, trial_id: int,
                lateness_ns: int, period_ns: int, compute_ns: int, overruns: int) -> None:
        """Write one tick's record (see `FIELDS`)."""
        n = self._n
        slot = n & self._mask
        self._seq[slot] = n + n + 1
        gev = (_HEEL_STRIKE if frame.heel_strike else 0) | (_TOE_OFF if frame.toe_off else 0)
        self._pack(
            self._buf, _RING_OFF + slot * SLOT_BYTES + 8,
            tick, frame.t_ns, cmd.gait_state, cmd.mode, cmd.events, gev, flags, version,
            trial_id, frame.knee_angle_deg, frame.knee_velocity_deg_s,
            cmd.reference_knee_angle_deg, frame.reference_knee_velocity_deg_s,
            cmd.tau_impedance_nm, cmd.tau_adaptive_nm, cmd.knee_torque_nm, frame.knee_torque_nm,
            frame.thigh_angle_deg, frame.sound_thigh_angle_deg, frame.sound_shank_angle_deg,
            frame.sound_thigh_velocity_deg_s, frame.sound_shank_velocity_deg_s,
            lateness_ns, period_ns, compute_ns, overruns,
            frame.falls, 1 if frame.fallen else 0, frame.contacts, frame.hip_height_m,
            frame.trunk_angle_deg, frame.foot_angle_deg, frame.sound_foot_angle_deg)
        self._seq[slot] = n + n + 2
        n += 1
        h = self._hdr
        h[5] = n  # H.WRITE_COUNT
        self._n = n
        # how long the gait state has lasted and the knee's range in it: a page opened later still sees it
        k = frame.knee_angle_deg
        if cmd.gait_state != self._gait:
            self._gait, self._peak, self._low = cmd.gait_state, -math.inf, math.inf
            h[21] = tick  # H.GAIT_SINCE_TICK
            h[22] = h[23] = _NO_MDEG
        if -1e6 < k < 1e6:   # a bad frame's NaN or inf is no extreme
            if k > self._peak:
                self._peak = k
                h[22] = int(k * 1000.0)  # H.GAIT_PEAK_MDEG
            if k < self._low:
                self._low = k
                h[23] = int(k * 1000.0)  # H.GAIT_LOW_MDEG

    def publish_counters(self, ticks: int, overruns: int, late_250us: int, late_1ms: int, max_lateness_ns: int,
                         max_compute_ns: int, heartbeat_ns: int) -> None:
        """Publish the cumulative timing counters (header words 11-16 and 19)."""
        h = self._hdr
        h[11] = ticks
        h[12] = overruns
        h[13] = late_250us
        h[14] = late_1ms
        h[15] = max_lateness_ns
        h[16] = max_compute_ns
        h[19] = heartbeat_ns

    def publish_config(self, doc: JsonObject) -> None:
        """Publish the applied configuration (JSON) under the config seqlock (not real-time)."""
        data = json.dumps(doc, sort_keys=True).encode()
        if len(data) > CFG_BYTES:
            raise IpcError(f"configuration of {len(data)} bytes exceeds the {CFG_BYTES}-byte area")
        h = self._hdr
        s = int(h[H.CFG_SEQ])
        h[H.CFG_SEQ] = s + 1 if s % 2 == 0 else s + 2
        self._buf[_CFG_OFF:_CFG_OFF + len(data)] = data
        h[H.CFG_LEN] = len(data)
        h[H.CFG_SEQ] = int(h[H.CFG_SEQ]) + 1


@dataclass
class Batch:
    """Records read by `RingReader.read_new`.

    Attributes
    ----------
    records : numpy.ndarray
        Structured array (`RECORD_DTYPE`), oldest first, only complete untorn records.
    lost : int
        Records that were overwritten before this reader got to them (reader overrun).
    """

    records: npt.NDArray[np.void]
    lost: int


class TickClock(NamedTuple):
    """The loop's absolute schedule: the deadline of tick ``i`` is ``t0_ns + i * period_ns`` (CLOCK_MONOTONIC, ns)."""

    t0_ns: int
    period_ns: int


class RingReader:
    """A reader of the ring. Any number of readers, attached at any time, never felt by the writer.

    Parameters
    ----------
    seg : Segment
    start : {"latest", "oldest"}
        Begin with the next record to be written, or with the oldest one still in the ring.
    """

    #: Records closer than this to being overwritten are skipped at once rather than copied.
    GUARD = 8

    def __init__(self, seg: Segment, start: str = "latest") -> None:
        self._seg = seg
        self._ring = seg.ring()
        self._seq = self._ring["seq"]
        self._n_slots = seg.n_slots
        w = self.write_count()
        self.cursor = w if start == "latest" else max(0, w - self._n_slots + self.GUARD)
        self.lost_total = 0

    def write_count(self) -> int:
        """Records the writer has published so far."""
        return int(self._seg.header[H.WRITE_COUNT])

    def _copy(self, first: int, last: int) -> tuple[npt.NDArray[np.void], int]:
        # Copy records [first, last) and keep the untorn ones; returns (records, dropped).
        idx = np.arange(first, last, dtype=np.int64)
        slots = idx & (self._n_slots - 1)
        expected = 2 * idx + 2
        before = self._seq[slots]
        data = self._ring[slots]
        after = self._seq[slots]
        ok = (before == expected) & (after == expected)
        if ok.all():
            return data, 0
        return data[ok], int((~ok).sum())

    def read_new(self, max_records: int | None = None) -> Batch:
        """Every record published since the last call (at most ``max_records``, the newest kept)."""
        w = self.write_count()
        lost = 0
        oldest = w - self._n_slots + self.GUARD
        if self.cursor < oldest:
            lost += oldest - self.cursor
            self.cursor = oldest
        if max_records is not None and w - self.cursor > max_records:
            self.cursor = w - max_records
        if w <= self.cursor:
            return Batch(np.empty(0, RECORD_DTYPE), lost)
        data, dropped = self._copy(self.cursor, w)
        self.cursor = w
        lost += dropped
        self.lost_total += lost
        return Batch(data, lost)

    def latest(self, n: int) -> npt.NDArray[np.void]:
        """The newest ``n`` complete records (fewer if fewer exist), without moving the cursor."""
        w = self.write_count()
        first = max(0, w - min(n, self._n_slots - self.GUARD))
        if w <= first:
            return np.empty(0, RECORD_DTYPE)
        return self._copy(first, w)[0]

    def tick_clock(self) -> TickClock:
        """The loop's schedule from the header: the deadline of tick 0 and the period, ns.

        (0, 0) before the loop set its first deadline, and once the segment is closed.
        """
        if self._seg.closed:
            return TickClock(0, 0)
        h = self._seg.header
        return TickClock(int(h[H.T_START_NS]), int(h[H.PERIOD_NS]))

    def counters(self) -> JsonObject:
        """The controller's cumulative counters and life-cycle words from the header."""
        h = self._seg.header.copy()
        return {
            "state": Lifecycle(int(h[H.STATE])).name.lower(),
            "pid": int(h[H.WRITER_PID]),
            "exit_code": int(h[H.EXIT_CODE]),
            "plant": PLANT_NAMES.get(int(h[H.PLANT]), "unknown"),
            "rt_flags": int(h[H.RT_FLAGS]),
            "ticks": int(h[H.TICKS]),
            "overruns": int(h[H.OVERRUNS]),
            "late_gt_250us": int(h[H.LATE_250US]),
            "late_gt_1ms": int(h[H.LATE_1MS]),
            "max_lateness_ns": int(h[H.MAX_LATENESS_NS]),
            "max_compute_ns": int(h[H.MAX_COMPUTE_NS]),
            "heartbeat_ns": int(h[H.HEARTBEAT_NS]),
            "cmd_max_ns": int(h[H.CMD_MAX_NS]),
            "records": int(h[H.WRITE_COUNT]),
            "gait_since_tick": int(h[H.GAIT_SINCE_TICK]),
            "gait_peak_deg": None if h[H.GAIT_PEAK_MDEG] == _NO_MDEG else int(h[H.GAIT_PEAK_MDEG]) / 1000.0,
            "gait_low_deg": None if h[H.GAIT_LOW_MDEG] == _NO_MDEG else int(h[H.GAIT_LOW_MDEG]) / 1000.0,
        }

    def config(self, retries: int = 100) -> JsonObject | None:
        """The controller's applied configuration (None before the controller published one)."""
        h = self._seg.header
        buf = self._seg.buf
        for _ in range(retries):
            s1 = int(h[H.CFG_SEQ])
            if s1 == 0:
                return None
            if s1 % 2:
                time.sleep(0.0002)
                continue
            n = int(h[H.CFG_LEN])
            data = bytes(buf[_CFG_OFF:_CFG_OFF + n])
            if int(h[H.CFG_SEQ]) == s1:
                doc: JsonObject = json.loads(data)
                return doc
        raise IpcError("the controller's configuration kept changing while being read")


# ---------------------------------------------------------------------------------------------
# Command mailbox
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Reply:
    """The controller's answer to one command.

    Attributes
    ----------
    accepted : bool
    reason : str
        Why it was refused (empty when accepted).
    detail : dict
        What the controller reports back, e.g. the schedule version now in force.
    """

    accepted: bool
    reason: str
    detail: JsonObject

    def raise_if_refused(self) -> Reply:
        """Return self, or raise `CommandRefused` with the reason."""
        if not self.accepted:
            raise CommandRefused(self.reason)
        return self


class MailboxClient:
    """The sending side. Thread- and process-safe; blocks only the caller, never the controller.

    Clients in several processes (server, command-line tools) take turns through an advisory
    ``flock`` on the segment's file; the controller never takes it.
    """

    def __init__(self, seg: Segment) -> None:
        self._seg = seg
        self._hdr = seg.header
        self._lock = threading.Lock()
        self._fd = os.open(os.path.join("/dev/shm", seg.name.lstrip("/")), os.O_RDONLY)

    def close(self) -> None:
        """Release the file descriptor of the turn-taking lock."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def send(self, command: JsonObject, timeout_s: float = 1.0) -> Reply:
        """Send ``command`` (``{"op": ..., ...}``) and wait for the controller's reply.

        Raises
        ------
        TimeoutError
            The controller did not answer within ``timeout_s`` (it is not running).
        """
        data = json.dumps(command).encode()
        if len(data) > REQ_BYTES:
            return Reply(False, f"command of {len(data)} bytes exceeds {REQ_BYTES} bytes", {})
        deadline = time.monotonic() + timeout_s
        with self._lock, _flocked(self._fd):
            h = self._hdr
            # A request left by a previous (crashed) client: wait for its answer first.
            while int(h[H.REP_SEQ]) != int(h[H.REQ_SEQ]):
                if time.monotonic() > deadline:
                    raise TimeoutError("the controller is not answering commands")
                time.sleep(0.0005)
            self._seg.buf[_REQ_OFF:_REQ_OFF + len(data)] = data
            h[H.REQ_LEN] = len(data)
            seq = int(h[H.REQ_SEQ]) + 1
            h[H.REQ_SEQ] = seq
            while int(h[H.REP_SEQ]) != seq:
                if time.monotonic() > deadline:
                    raise TimeoutError("the controller did not answer within "
                                       f"{timeout_s:g} s; is it running?")
                time.sleep(0.0005)
            n = int(h[H.REP_LEN])
            doc = json.loads(bytes(self._seg.buf[_REP_OFF:_REP_OFF + n]))
        return Reply(bool(doc["accepted"]), str(doc.get("reason", "")), doc.get("detail", {}))


@contextlib.contextmanager
def _flocked(fd: int) -> Iterator[None]:
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)


class MailboxServer:
    """The controller's side: `pending` is the tick's non-blocking poll.

    Real-time: `pending` reads one int64 word and compares it; everything else runs only when
    a command is there, in the idle part of a tick.
    """

    def __init__(self, seg: Segment) -> None:
        self._seg = seg
        self._hdr = seg.header
        self._answered = self._taken = int(self._hdr[H.REP_SEQ])
        if self.pending():  # left for a controller that is gone: refuse rather than apply late
            self.take()
            self.answer(False, "the controller restarted before applying this command; send it again")

    def pending(self) -> bool:
        """True when a command is waiting."""
        waiting: bool = self._hdr[32] != self._answered  # H.REQ_SEQ
        return waiting

    def take(self) -> JsonObject | str:
        """The waiting command as a dict, or a string saying why it could not be decoded."""
        self._taken = int(self._hdr[H.REQ_SEQ])
        n = int(self._hdr[H.REQ_LEN])
        try:
            doc = json.loads(bytes(self._seg.buf[_REQ_OFF:_REQ_OFF + n]))
        except ValueError as exc:
            return f"command is not valid JSON: {exc}"
        if not isinstance(doc, dict) or not isinstance(doc.get("op"), str):
            return 'command must be a JSON object with an "op" field'
        return doc

    def answer(self, accepted: bool, reason: str = "", detail: JsonObject | None = None) -> None:
        """Reply to the waiting command."""
        data = json.dumps({"accepted": accepted, "reason": reason, "detail": detail or {}}).encode()
        if len(data) > REP_BYTES:
            data = json.dumps({"accepted": accepted, "reason": reason[:1000], "detail": {}}).encode()
        h = self._hdr
        seq = self._taken
        self._seg.buf[_REP_OFF:_REP_OFF + len(data)] = data
        h[H.REP_LEN] = len(data)
        h[H.REP_SEQ] = seq
        self._answered = seq
