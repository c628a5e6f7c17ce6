"""The 1 kHz scheduler: absolute deadlines, hybrid sleep-then-spin wait, timing statistics.

Each tick: wait for its deadline -> ``plant.read()`` -> ``law.step`` -> ``plant.write()`` ->
publish the record to the telemetry ring -> (rarely) serve one mailbox command in the time
left before the next deadline.

Scheduling (measured: docs/realtime.md, "Why the loop is built so"): deadline ``i`` is ``t0 + i * period_ns`` on
``time.perf_counter_ns`` (CLOCK_MONOTONIC). The loop sleeps until ``spin_ns`` before the
deadline and spins for the rest, which removes the wake-up latency of ``sleep``. A wake-up
that comes a whole period or more late has missed deadlines: they are counted as overruns and
skipped, and the actuator holds the last command meanwhile. The law is never run twice in a
row to "catch up", which would feed it a stale clock.

`enter_realtime` asks for SCHED_FIFO with SCHED_RESET_ON_FORK (a child started later must
not inherit the real-time policy and starve the loop), pins the process to one CPU and locks
its memory; each step that is not permitted is reported as a clear warning and the loop
runs at normal priority.
"""

from __future__ import annotations

import array
import contextlib
import ctypes
import ctypes.util
import gc
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .. import law
from ..errors import ParameterError, PlantError
from ..law.frames import SensorFrame
from ..law.params import ControllerConfig, parse
from ..units import DEG_PER_RAD
from .commands import COMMANDS
from .ipc import Flag, H, JsonObject, MailboxServer, RingWriter, RtFlag, Segment
from .plant import Plant, PlantCapabilities

PERIOD_NS = 1_000_000
#: Sleep until this long before the deadline, then spin (docs/realtime.md, "Why the loop is built so").
SPIN_NS = 200_000
RT_PRIORITY = 50
_ESTOP = int(Flag.ESTOP)


# ---------------------------------------------------------------------------------------------
# Real-time set-up
# ---------------------------------------------------------------------------------------------

@dataclass
class RtStatus:
    """What `enter_realtime` obtained.

    Attributes
    ----------
    fifo : bool
        SCHED_FIFO (with reset-on-fork) is in force.
    cpu : int or None
        The CPU the process is pinned to.
    mlocked : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` succeeded.
    warnings : list of str
        One line per step that was not permitted, saying what to do.
    """

    fifo: bool = False
    cpu: int | None = None
    mlocked: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def flags(self) -> int:
        """`controller.runtime.ipc.RtFlag` bits."""
        return int((RtFlag.FIFO if self.fifo else 0) | (RtFlag.PINNED if self.cpu is not None else 0)
                   | (RtFlag.MLOCKED if self.mlocked else 0))


_HOW_TO_RT = ("run as root, or give the interpreter CAP_SYS_NICE and CAP_IPC_LOCK "
              "(setcap cap_sys_nice,cap_ipc_lock+ep <python>), or allow it in "
              "/etc/security/limits.conf ('<user> - rtprio 60' and '<user> - memlock unlimited')")


def default_cpu() -> int:
    """The CPU the loop is pinned to by default: the highest one this process may use."""
    return max(os.sched_getaffinity(0))


def enter_realtime(priority: int = RT_PRIORITY, cpu: int | None = -1, lock_memory: bool = True) -> RtStatus:
    """Raise this process to real-time scheduling as far as permitted.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority, 1-99.
    cpu : int or None
        CPU to pin to; -1 picks `default_cpu`, None leaves the affinity alone.
    lock_memory : bool
        Lock all current and future pages (no page faults in the loop).

    Returns
    -------
    RtStatus
        Never raises for a refused step: it is reported in ``warnings``.
    """
    st = RtStatus()
    if cpu is not None:
        cpu = default_cpu() if cpu == -1 else cpu
        try:
            os.sched_setaffinity(0, {cpu})
            st.cpu = cpu
        except OSError as exc:
            st.warnings.append(f"could not pin the controller to CPU {cpu} ({exc.strerror})")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
        st.fifo = True
    except OSError as exc:
        st.warnings.append(f"real-time priority (SCHED_FIFO {priority}) refused ({exc.strerror}): "
                           f"the loop runs at normal priority and will be late under load; {_HOW_TO_RT}")
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(1 | 2) == 0:  # MCL_CURRENT | MCL_FUTURE
            st.mlocked = True
        else:
            err = ctypes.get_errno()
            st.warnings.append(f"could not lock memory (mlockall: {os.strerror(err)}): page faults "
                               f"may stall the loop; {_HOW_TO_RT}")
    return st


def leave_realtime() -> None:
    """Back to SCHED_OTHER (for a process that goes on after its loop, e.g. the benchmark)."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def freeze_heap() -> None:
    """Move the start-up heap out of the collector's reach, then switch automatic gc off.

    With the heap frozen a full collection would still cost ms; with gc off none happens in
    the loop. The tick creates no reference cycles, so nothing leaks (docs/realtime.md).
    """
    gc.collect()
    gc.freeze()
    gc.disable()


# ---------------------------------------------------------------------------------------------
# Timing statistics
# ---------------------------------------------------------------------------------------------

class TimingStats:
    """Per-tick lateness, period and compute time in preallocated rings, plus counters.

    Parameters
    ----------
    capacity : int
        Ticks kept (rounded up to a power of two); the newest ones win.

    Attributes
    ----------
    lateness_ns, period_ns, compute_ns : array.array of int64
        Indexed by executed tick ``k & (capacity - 1)``.
    count : int
        Executed ticks recorded.
    """

    def __init__(self, capacity: int = 1 << 16) -> None:
        cap = 1 << max(1, (capacity - 1).bit_length())
        self.capacity = cap
        self.mask = cap - 1
        self.lateness_ns = array.array("q", bytes(8 * cap))
        self.period_ns = array.array("q", bytes(8 * cap))
        self.compute_ns = array.array("q", bytes(8 * cap))
        self.count = 0
        self.overruns = 0
        self.late_250us = 0
        self.late_1ms = 0
        self.max_lateness_ns = 0
        self.max_compute_ns = 0
        self.t_first_ns = 0
        self.t_last_ns = 0

    def _window(self, a: array.array[int], skip: int = 0) -> npt.NDArray[np.int64]:
        n = min(self.count, self.capacity)
        v = np.frombuffer(a, np.int64)
        if self.count <= self.capacity:
            return v[skip:n].copy()
        k = self.count & self.mask
        return np.concatenate((v[k:], v[:k]))

    def summary(self) -> dict[str, Any]:
        """Statistics over the kept window (allocates; call outside the loop).

        Returns
        -------
        dict
            ``ticks``, ``achieved_hz``, ``period_err_us`` {p50, p99, p999, max}, ``late_pct``
            {gt_250us, gt_1ms}, ``lateness_us`` {p50, p99, max}, ``compute_us`` {p50, p99, max},
            ``overruns``. The first tick has no period and is left out of the period figures.
        """
        late = self._window(self.lateness_ns)
        per = self._window(self.period_ns, skip=1 if self.count <= self.capacity else 0)
        comp = self._window(self.compute_ns)
        n = self.count
        span = self.t_last_ns - self.t_first_ns
        hz = (n - 1) * 1e9 / span if n > 1 and span > 0 else 0.0
        err = np.abs(per - PERIOD_NS) / 1e3 if per.size else np.zeros(1)

        def pct(x: npt.NDArray[np.float64], q: float) -> float:
            return round(float(np.percentile(x, q)), 2) if x.size else 0.0

        late_us = late / 1e3 if late.size else np.zeros(1)
        comp_us = comp / 1e3 if comp.size else np.zeros(1)
        return {
            "ticks": n,
            "achieved_hz": round(hz, 3),
            "period_err_us": {"p50": pct(err, 50), "p99": pct(err, 99), "p999": pct(err, 99.9),
                              "max": round(float(err.max()), 2)},
            "late_pct": {"gt_250us": round(100.0 * self.late_250us / max(n, 1), 4),
                         "gt_1ms": round(100.0 * self.late_1ms / max(n, 1), 4)},
            "lateness_us": {"p50": pct(late_us, 50), "p99": pct(late_us, 99),
                            "max": round(self.max_lateness_ns / 1e3, 2)},
            "compute_us": {"p50": pct(comp_us, 50), "p99": pct(comp_us, 99),
                           "max": round(self.max_compute_ns / 1e3, 2)},
            "overruns": self.overruns,
        }


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------

def _warm_frame(frame: SensorFrame, t_ns: int, knee_deg: float) -> SensorFrame:
    frame.t_ns = frame.knee_t_ns = frame.imu_t_ns = t_ns
    frame.knee_angle_deg = knee_deg
    frame.knee_velocity_deg_s = 300.0 * math.cos(t_ns * 1e-9 * 2 * math.pi)
    return frame


class Loop:
    """The real-time loop around one plant.

    Parameters
    ----------
    plant : controller.runtime.plant.Plant
        Started by `run` and stopped when it returns.
    config : ControllerConfig
        The configuration to start with (validated; compiled here).
    segment : Segment or None
        Telemetry and mailbox; None runs without (benchmarks of the bare loop).
    period_ns, spin_ns : int
        Tick period and spin phase, ns.
    stats : TimingStats or None
        Where timing is kept (default: the newest 65536 ticks).
    """

    def __init__(self, plant: Plant, config: ControllerConfig, segment: Segment | None = None,
                 period_ns: int = PERIOD_NS, spin_ns: int = SPIN_NS, stats: TimingStats | None = None) -> None:
        self.plant = plant
        self.config = config
        self.tcfg = law.compile_config(config)
        self.period_ns = period_ns
        self.spin_ns = spin_ns
        self.stats = stats or TimingStats()
        self.segment = segment
        self.ring = RingWriter(segment) if segment is not None else None
        self.mailbox = MailboxServer(segment) if segment is not None else None
        self.trial_id = 0
        self.trial_label = ""
        self.state: law.TickState | None = None
        self._running = False
        self._stop_requested = False
        self._plant_started = False
        self._frame: SensorFrame | None = None
        self._base_flags = self._flags()
        self._tare_end_ns = 0        # perf_counter_ns at which a running tare is finished
        self._tare_status: JsonObject = {"state": "idle", "seq": 0}

    @property
    def plant(self) -> Plant:
        """The plant the loop drives; setting one checks its capabilities (`PlantCapabilities`), once."""
        return self._plant

    @plant.setter
    def plant(self, plant: Plant) -> None:
        self._plant = plant
        self.capabilities = PlantCapabilities.of(plant)

    @property
    def tick_state(self) -> law.TickState:
        """The tick's state; it exists once the loop runs (the only time commands are served)."""
        if self.state is None:
            raise RuntimeError("the loop has not started: no tick state yet")
        return self.state

    # -- control from outside the tick (signal handlers, tests) ---------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler, and before `run`)."""
        self._stop_requested = True
        self._running = False

    # -- warm-up ----------------------------------------------------------------------------------
    def warm(self, ticks: int = 2000) -> None:
        """Run every code path of the tick before the first real one (JIT, caches, quickening).

        The law is run on throw-away states for each impedance model and HuMRAC setting; the
        command path (JSON, validation, compilation) is run once on a copy of the config.
        """
        frame = SensorFrame()
        for neur in ("viscimp", "neurimp"):
            for humrac in (False, True):
                cfg = self.config.model_copy(update={
                    "schedule": self.config.schedule.model_copy(update={"impedance": neur}),
                    "humrac_enabled": humrac})
                tc = law.compile_config(parse(ControllerConfig, cfg.model_dump()))
                st = law.TickState(tc, 0.0)
                for i in range(ticks // 4):
                    t = 1_000_000 * (i + 1)
                    law.step(st, _warm_frame(frame, t, 30.0 + 30.0 * math.sin(t * 2e-9 * math.pi)), tc)
        self.apply_config(self.config, publish=False)
        self.state = None

    # -- commands (idle phase of a tick) --------------------------------------------------------
    def _flags(self) -> int:
        f = (Flag.HUMRAC if self.tcfg.humrac_enabled else 0) | (Flag.TRIAL if self.trial_id else 0)
        return int(f | (Flag.NEURIMP if self.tcfg.neurimp else 0))  # a plain int for the tick

    def apply_config(self, config: ControllerConfig, publish: bool = True) -> None:
        """Compile ``config`` and run the next ticks on it (bumpless: `controller.law.tick`)."""
        tcfg = law.compile_config(config)
        self.config = config
        self.tcfg = tcfg
        self._base_flags = self._flags()
        if publish and self.ring is not None:
            self.publish_config()

    def publish_config(self) -> None:
        """Publish the applied configuration and run-time flags to readers."""
        if self.ring is None:
            return
        self.ring.publish_config({
            "config": self.config.model_dump(mode="json"),
            "estop": bool(self.state.safety.estop) if self.state is not None else False,
            "trial_id": self.trial_id, "trial_label": self.trial_label,
            "tare": self._tare_status,
        })

    def new_config(self, **update: Any) -> ControllerConfig:
        """The applied configuration with ``update``'s fields replaced, validated again."""
        doc = self.config.model_dump()
        doc.update(update)
        return parse(ControllerConfig, doc)   # validated again, here, in the controller

    def handle(self, cmd: JsonObject) -> tuple[bool, str, JsonObject]:
        """Validate and apply one mailbox command; returns (accepted, reason, detail).

        A refused command changes nothing. Never raises.
        """
        try:
            return self._handle(cmd)
        except ParameterError as exc:
            return False, str(exc), {"problems": exc.problems}
        except Exception as exc:  # a bad command must never stop the loop
            return False, f"{type(exc).__name__}: {exc}", {}

    def _handle(self, cmd: JsonObject) -> tuple[bool, str, JsonObject]:
        op = cmd.get("op")
        operation = COMMANDS.get(op) if isinstance(op, str) else None
        if operation is None:
            return False, f"unknown command {op!r}; known: {', '.join(sorted(COMMANDS))}", {}
        refused = operation.apply(self, cmd)
        if refused is not None:
            return False, refused[0], refused[1]
        return True, "", {"version": self.config.schedule.version,
                          "humrac_enabled": self.config.humrac_enabled,
                          "estop": bool(self.tick_state.safety.estop), "trial_id": self.trial_id,
                          "tare": self._tare_status}

    # -- what the mailbox's operations (`controller.runtime.commands`) read and change ----------
    @property
    def frame(self) -> SensorFrame | None:
        """The latest sensor frame (None before the first tick)."""
        return self._frame

    def set_trial(self, trial_id: int, label: str) -> None:
        """Start (``trial_id > 0``) or end (0) the trial the records are tagged with."""
        self.trial_id = trial_id
        self.trial_label = label
        self._base_flags = self._flags()
        self.publish_config()

    @property
    def tare_status(self) -> JsonObject:
        """The static tare's state as published: idle, running, done or refused."""
        return self._tare_status

    @property
    def tare_running(self) -> bool:
        """A tare is being collected."""
        return bool(self._tare_end_ns)

    def begin_tare(self, end_ns: int, duration_s: float) -> None:
        """Collect the tare until ``end_ns`` (perf_counter_ns); a tick's idle phase finishes it."""
        self._tare_end_ns = end_ns
        self._tare_status = {"state": "running", "seq": self._tare_status["seq"] + 1, "duration_s": duration_s}
        self.publish_config()

    # -- static tare (a bounded procedure: begun by a command, finished in a tick's idle phase) ----
    def _finish_tare(self) -> None:
        """Apply the tare collected so far (idle phase of a tick); publish the outcome."""
        self._tare_end_ns = 0
        seq = self._tare_status["seq"]
        tare = self.capabilities.tare
        try:
            if tare is None:
                raise PlantError("this plant has no IMUs to tare")
            segments = tare.finish_tare()
        except Exception as exc:  # a refused tare, or a surprise: reported, never raised into the loop
            reason = str(exc) if isinstance(exc, PlantError) else f"{type(exc).__name__}: {exc}"
            self._tare_status = {"state": "refused", "seq": seq, "reason": reason}
        else:
            self._tare_status = {"state": "done", "seq": seq, "segments": {
                name: {"angle_offset_deg": round(v["angle_offset_deg"], 3),
                       "gyro_bias_deg_s": round(v["gyro_bias_rad_s"] * DEG_PER_RAD, 4),
                       "samples": v["samples"]} for name, v in segments.items()}}
        self.publish_config()

    def _serve_mailbox(self, now_ns: int, frame: SensorFrame) -> None:
        self._frame = frame
        mb, seg = self.mailbox, self.segment
        if mb is None or seg is None:
            return
        doc = mb.take()
        if isinstance(doc, str):
            mb.answer(False, doc)
        else:
            ok, reason, detail = self.handle(doc)
            mb.answer(ok, reason, detail)
        # the collector is off in the loop: free what validating the command left in cycles
        # (a young generation of one command: microseconds)
        gc.collect(1)
        took = time.perf_counter_ns() - now_ns
        hdr = seg.header
        if took > hdr[H.CMD_MAX_NS]:
            hdr[H.CMD_MAX_NS] = took

    # -- the loop ---------------------------------------------------------------------------------
    def start_plant(self) -> None:
        """Start the plant now (e.g. before going real-time: a JIT compile must not run at RT priority)."""
        if not self._plant_started:
            self.plant.start()
            self._plant_started = True

    def stop_plant(self) -> None:
        """Stop the plant if it was started."""
        if self._plant_started:
            self._plant_started = False
            self.plant.stop()

    def run(self, max_ticks: int | None = None, on_start: Callable[[], object] | None = None) -> TimingStats:
        """Start the plant (unless `start_plant` did) and run ticks until `stop` or ``max_ticks``.

        The plant is stopped when this returns or raises.

        Parameters
        ----------
        max_ticks : int or None
            Executed ticks to run; None: until `stop`.
        on_start : callable or None
            Called once after the plant started, just before the first deadline.

        Returns
        -------
        TimingStats
        """
        self.start_plant()
        try:
            frame = self.plant.read()
            self._frame = frame
            self.state = law.TickState(self.tcfg, frame.knee_angle_deg)
            if self.ring is not None:
                self.publish_config()
            if on_start is not None:
                on_start()
            self._running = not self._stop_requested
            self._run(max_ticks if max_ticks is not None else 1 << 62)
        finally:
            self._running = False
            self.stop_plant()
        return self.stats

    def _run(self, max_ticks: int) -> None:
        # realtime: everything below until the end of the while loop runs every tick.
        perf = time.perf_counter_ns
        sleep = time.sleep
        read = self.plant.read
        write = self.plant.write
        step = law.step
        ts = self.stats
        lat_a, per_a, comp_a = ts.lateness_ns, ts.period_ns, ts.compute_ns
        mask = ts.mask
        ring = self.ring
        # without a segment only ``publish`` is None: the tick calls the other two only after it
        publish = ring.publish if ring is not None else None
        counters = ring.publish_counters if ring is not None else _no_counters
        pending = self.mailbox.pending if self.mailbox is not None else _nothing_pending
        st = self.tick_state
        ss = st.safety
        tcfg = self.tcfg
        version = tcfg.version
        period = self.period_ns
        spin = self.spin_ns
        tare_end = self._tare_end_ns

        k = ts.count                 # executed ticks
        overruns = ts.overruns
        n250, n1ms = ts.late_250us, ts.late_1ms
        max_late, max_comp = ts.max_lateness_ns, ts.max_compute_ns
        end = k + max_ticks
        i = 0                        # index on the schedule
        t0 = perf() + period
        deadline = t0
        prev_wake = t0 - period
        if ts.count == 0:
            ts.t_first_ns = t0
        if self.segment is not None:
            self.segment.header[H.T_START_NS] = t0
            self.segment.header[H.PERIOD_NS] = period
        while self._running and k < end:
            rem = deadline - perf()
            if rem > spin:
                sleep((rem - spin) * 1e-9)
            while perf() < deadline:
                pass
            wake = perf()
            late = wake - deadline
            if late >= period:       # missed deadlines: the drive held the last command
                missed = late // period
                overruns += missed
                i += missed
                deadline += missed * period

            frame = read()
            st, cmd = step(st, frame, tcfg)
            write(cmd)
            compute = perf() - wake

            j = k & mask
            lat_a[j] = late
            per_a[j] = wake - prev_wake
            comp_a[j] = compute
            if late > max_late:
                max_late = late
            if late > 250_000:
                n250 += 1
                if late > 1_000_000:
                    n1ms += 1
            if compute > max_comp:
                max_comp = compute
            if publish is not None:
                publish(i, frame, cmd, self._base_flags | (_ESTOP if ss.estop else 0), version,
                        self.trial_id, late, wake - prev_wake, compute, overruns)
                if not k & 15:
                    counters(k + 1, overruns, n250, n1ms, max_late, max_comp, wake)
                if pending():
                    self._serve_mailbox(wake, frame)
                    tcfg = self.tcfg
                    version = tcfg.version
                    tare_end = self._tare_end_ns
                if tare_end and wake >= tare_end:
                    self._finish_tare()   # bounded: a few float operations per IMU
                    tare_end = 0
            prev_wake = wake
            k += 1
            i += 1
            deadline += period
        # end of the real-time part
        ts.count = k
        ts.overruns = overruns
        ts.late_250us, ts.late_1ms = n250, n1ms
        ts.max_lateness_ns, ts.max_compute_ns = max_late, max_comp
        ts.t_last_ns = prev_wake
        if ring is not None:
            counters(k, overruns, n250, n1ms, max_late, max_comp, prev_wake)


def _no_counters(ticks: int, overruns: int, late_250us: int, late_1ms: int, max_lateness_ns: int,
                 max_compute_ns: int, heartbeat_ns: int) -> None:
    """`RingWriter.publish_counters` of a loop without a segment."""


def _nothing_pending() -> bool:
    """`MailboxServer.pending` of a loop without a segment."""
    return False
