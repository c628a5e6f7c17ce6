"""Falls of the simulated patient outside a trial, stored as timed safety events as they happen.

A trial's falls are stored at its stop from its 1 kHz recording, each at its exact time
(`server.routes.trials`); between trials nothing records, so this thread watches the fall count
the controller publishes (since it started) and stores each new one with the time it was seen.
"""

from __future__ import annotations

import sqlite3
import threading

from sessions.clinic import Clinic

from .routes.commands import warn
from .telemetry import Telemetry

#: How often the count is read, s: a fall is stored within this of being seen.
POLL_S = 0.25


class FallLog:
    """Watches ``telemetry`` and appends a ``fall`` safety event (no session) per fall outside a trial."""

    def __init__(self, telemetry: Telemetry, clinic: Clinic):
        self._telemetry, self._clinic = telemetry, clinic
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kneetune-fall-log", daemon=True)
        self.stored = 0

    def start(self) -> FallLog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def _run(self) -> None:
        seen: int | None = None
        in_trial = False    # at the last read: a fall seen just after a trial stopped is in its recording
        while not self._stop.wait(POLL_S):
            try:
                patient = self._telemetry.status()["patient"]
                falls = None if patient is None else patient["falls"]
                trial_now = self._clinic.running_trial() is not None
                if falls is not None and seen is not None and falls > seen and not (trial_now or in_trial):
                    for k in range(seen + 1, falls + 1):
                        self._clinic.add_safety_event(None, None, "fall", "the simulated patient fell outside a "
                                                      f"trial (fall {k} since the controller started)")
                        self.stored += 1
                seen, in_trial = falls, trial_now    # a restarted controller counts from 0 again
            except (sqlite3.Error, OSError, ValueError, KeyError) as exc:
                warn(f"fall log: {exc}")
