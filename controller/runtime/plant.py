"""What the 1 kHz loop drives: the `Plant` protocol, and the capabilities a plant may add to it.

A plant, simulator or hardware alike, satisfies `Plant` by its members (a structural protocol:
the plants in `controller.sim` and `controller.hw` do not import this module, the runtime that
drives them does). What a plant can do beyond the tick it states by implementing a capability,
each a `runtime_checkable` protocol of its own: `Tareable` (IMUs to calibrate at rest),
`TorqueTracking` (an inner torque loop that measures its error), `HasDefaultConfig` (the
configuration to start it with). The runtime checks them with ``isinstance`` once, when it
takes the plant (`PlantCapabilities.of`), and keeps the result: nothing probes a plant later.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ..law.frames import Command, SensorFrame
from ..law.params import ControllerConfig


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


@runtime_checkable
class Tareable(Protocol):
    """A plant whose IMUs take a static calibration (tare) with the subject standing still and upright.

    ``begin_tare`` starts collecting samples; ``finish_tare``, called in the idle phase of a
    later tick (bounded: a few float operations per IMU), applies what was collected to every
    segment or to none, and returns per IMU position ``angle_offset_deg``, ``gyro_bias_rad_s``
    and ``samples``. It raises `controller.errors.PlantError` when the tare is refused (too few
    samples, the leg moved); nothing is changed then.
    """

    def begin_tare(self) -> None: ...

    def finish_tare(self) -> Mapping[str, Mapping[str, float]]: ...


@runtime_checkable
class TorqueTracking(Protocol):
    """A plant with an inner torque loop (the series-elastic actuator's) that measures its tracking error.

    ``torque_tracking`` returns ``rms_nm``, ``max_abs_nm``, ``samples`` and ``saturated`` over
    the torque-mode ticks so far (``reset``: then start counting anew).
    """

    def torque_tracking(self, reset: bool = False) -> Mapping[str, float]: ...


@runtime_checkable
class HasDefaultConfig(Protocol):
    """A plant that proposes the configuration the controller starts it with (else `ControllerConfig()`)."""

    def default_config(self) -> ControllerConfig: ...


@dataclass(frozen=True, slots=True)
class PlantCapabilities:
    """What one plant supports beyond `Plant`: each capability, or None where it has not got it.

    Made once, by `of`, when the runtime takes the plant.
    """

    #: the plant's `Plant.kind`; '' for an object that is no whole `Plant` (a test's stand-in)
    kind: str
    tare: Tareable | None = None
    torque_loop: TorqueTracking | None = None
    defaults: HasDefaultConfig | None = None

    @classmethod
    def of(cls, plant: object) -> PlantCapabilities:
        """Check ``plant`` against `Plant` and each capability."""
        return cls(kind=plant.kind if isinstance(plant, Plant) else "",
                   tare=plant if isinstance(plant, Tareable) else None,
                   torque_loop=plant if isinstance(plant, TorqueTracking) else None,
                   defaults=plant if isinstance(plant, HasDefaultConfig) else None)
