"""The server's view of the controller: ring reader, counters, config and command mailbox.

The server only reads the shared-memory segment (and sends commands through the mailbox); it
can attach before the controller runs, while it runs, or after it died.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from controller.law.frames import Contact
from controller.law.safety import describe
from controller.runtime.ipc import (
    Flag,
    IpcError,
    MailboxClient,
    Reply,
    RingReader,
    RtFlag,
    Segment,
)
from controller.runtime.loop import PERIOD_NS

from .settings import Settings


def describe_contacts(bits: int) -> list[str]:
    """Names of the `controller.law.frames.Contact` bits set in ``bits``, e.g. ``["prosthetic_heel"]``."""
    return [name.lower() for name in ("PROSTHETIC_HEEL", "PROSTHETIC_TOE", "SOUND_HEEL", "SOUND_TOE")
            if bits & Contact[name]]


class Telemetry:
    """Access to one controller segment (or to none, when the server runs without a controller).

    Parameters
    ----------
    settings : Settings
        ``shm_name`` names the segment; None gives a telemetry that reports no controller.
    """

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._seg: Segment | None = None
        self._reader: RingReader | None = None
        self._mailbox: MailboxClient | None = None
        self._lock = threading.Lock()

    def _attach(self) -> Segment | None:
        with self._lock:
            if self._seg is None and self.settings.shm_name:
                try:
                    self._seg = Segment.attach(self.settings.shm_name)
                except IpcError:
                    return None
                self._reader = RingReader(self._seg)
                self._mailbox = MailboxClient(self._seg)
            return self._seg

    def close(self) -> None:
        """Detach (the segment stays for the others)."""
        with self._lock:
            if self._mailbox is not None:
                self._mailbox.close()
            self._reader = self._mailbox = None
            if self._seg is not None:
                self._seg.close()
                self._seg = None

    def reader(self, start: str = "latest") -> RingReader:
        """A new ring reader with its own cursor (one per stream or recorder)."""
        seg = self._attach()
        if seg is None:
            raise IpcError("no controller segment")
        return RingReader(seg, start)

    def send(self, command: dict[str, Any], timeout_s: float = 1.0) -> Reply:
        """Send a mailbox command (blocking the caller only; run it in a worker thread)."""
        if self._attach() is None:
            return Reply(False, "no controller is attached to this server", {})
        assert self._mailbox is not None
        try:
            return self._mailbox.send(command, timeout_s)
        except TimeoutError as exc:   # sent, no answer: it may still be applied
            return Reply(False, str(exc), {"unconfirmed": True})

    def config(self) -> dict[str, Any] | None:
        """The controller's applied configuration and run-time flags (None if unknown)."""
        if self._attach() is None:
            return None
        assert self._reader is not None
        return self._reader.config()

    def status(self) -> dict[str, Any]:
        """The body of ``GET /api/status``: loop health over the last window, safety, and the
        simulated patient (``None`` for a plant that does not sense a body, e.g. the hardware)."""
        seg = self._attach()
        ctl: dict[str, Any] = {
            "running": False, "plant": self.settings.plant, "lifecycle": "absent", "state": None,
            "loop_hz": None, "period_err_p99_us": None, "overruns": None, "ticks": None,
            "late_gt_1ms": None, "rt_priority": False, "pid": None, "exit_code": None, "error": "",
            "stalled": False, "stall_max_ms": None}
        safety: dict[str, Any] = {"estop": None, "events": [], "mode": None}
        patient: dict[str, Any] | None = None
        if seg is None:
            return {"controller": ctl, "safety": safety, "patient": patient}
        assert self._reader is not None
        c = self._reader.counters()
        age_s = (time.perf_counter_ns() - c["heartbeat_ns"]) / 1e9 if c["heartbeat_ns"] else None
        running = c["state"] == "running" and age_s is not None and age_s < self.settings.heartbeat_timeout_s
        stalled = c["state"] == "running" and age_s is not None and age_s > self.settings.stall_threshold_s
        ctl.update(running=running, stalled=stalled, plant=c["plant"], lifecycle=c["state"], overruns=c["overruns"],
                   ticks=c["ticks"], late_gt_1ms=c["late_gt_1ms"], pid=c["pid"] or None,
                   rt_priority=bool(c["rt_flags"] & RtFlag.FIFO), heartbeat_age_s=age_s,
                   exit_code=c["exit_code"] if c["state"] in ("failed", "died", "stopped") else None,
                   error=seg.error(), command_max_us=round(c["cmd_max_ns"] / 1e3, 1))
        rec = self._reader.latest(int(self.settings.status_window_s * 1e9 / PERIOD_NS))
        if rec.size:
            last = rec[-1]
            ctl["state"] = int(last["gait_state"])
            since = int(last["tick"]) - c["gait_since_tick"]
            if since >= 0:   # how long the state lasts, whenever a page opened
                ctl["state_since_s"] = round(since * PERIOD_NS / 1e9, 3)
                ctl["state_knee_peak_deg"], ctl["state_knee_low_deg"] = c["gait_peak_deg"], c["gait_low_deg"]
            ctl["schedule_version"] = int(last["schedule_version"])
            ctl["trial_id"] = int(last["trial_id"]) or None
            ctl["humrac_enabled"] = bool(last["flags"] & Flag.HUMRAC)
            ctl["impedance"] = "neurimp" if last["flags"] & Flag.NEURIMP else "viscimp"
            if rec.size > 2:
                per = rec["period_ns"][1:]
                ctl["loop_hz"] = round(per.size * 1e9 / float(per.sum()), 2)
                ctl["period_err_p99_us"] = round(float(np.percentile(np.abs(per - PERIOD_NS), 99)) / 1e3, 1)
                longest_ns = int(per.max())
                if longest_ns > self.settings.stall_threshold_s * 1e9:
                    ctl["stall_max_ms"] = round(longest_ns / 1e6, 1)
            ev = int(np.bitwise_or.reduce(rec["safety_events"]))
            safety.update(estop=bool(last["flags"] & Flag.ESTOP), events=describe(ev),
                          mode={0: "off", 1: "passive_damping", 2: "torque"}.get(int(last["mode"])))
            if int(last["contacts"]) >= 0:   # a simulated patient: it senses its body
                patient = {"falls": int(last["falls"]), "fallen": bool(last["fallen"]),
                           "contacts": describe_contacts(int(last["contacts"]))}
        return {"controller": ctl, "safety": safety, "patient": patient}
