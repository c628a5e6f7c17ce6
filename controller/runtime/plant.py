"""The `Plant` protocol: what the 1 kHz loop drives, simulator or hardware alike."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ..law.frames import Command, SensorFrame


@runtime_checkable
class Plant(Protocol):
    """A knee the controller can run.

    The loop calls ``start()`` once, then every tick ``read()`` followed by ``write()``, and
    ``stop()`` at the end (also after an error). ``read`` and ``write`` never block for longer
    than a fraction of a tick and never raise for bad data: a plant reports stale or invalid
    sensors through the frame's sample times and NaNs, which the safety layer acts on.

    ``read()`` may return the same preallocated frame object every tick.
    """

    #: "sim" or "hardware"
    kind: str

    def start(self) -> None: ...

    def read(self) -> SensorFrame: ...

    def write(self, command: Command) -> None: ...

    def stop(self) -> None: ...
