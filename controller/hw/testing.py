"""Helpers for tests and benchmarks: the ANGELAA plant on emulated devices, a torque step."""

from __future__ import annotations

import math
import time

from ..law.frames import Command, DriveMode
from .angelaa import AngelaaHardware
from .emulators import EmulatorRig


def emulated_plant(*, walk: bool = True, knee_locked_deg: float | None = None, process: bool = True,
                   start: bool = False, supervise: bool = True, stop_rig_with_plant: bool = False,
                   realtime: bool = False, physics: str = "patient"):
    """Start the emulated board and IMUs on ptys and build an `AngelaaHardware` on them.

    Parameters
    ----------
    walk : bool
        Emulate level walking (else quiet standing).
    physics : {"patient", "walking", "replay"}
        Walking: the virtual patient on the actuator's torque (default), the older walking
        simulator's leg driven by it, or Winter's (2009) stride played back whatever the torque
        (`EmulatorRig`).
    knee_locked_deg : float or None
        Lock the knee joint at this angle instead (for torque-loop tests).
    process : bool
        Run the emulators in a child process (default; keeps the GIL and core free).
    start : bool
        Also call ``plant.start()`` (opens and configures every port).
    supervise : bool
        Run the plant's reconnect thread.
    stop_rig_with_plant : bool
        Let ``plant.stop()`` also end the emulators (for callers that only hold the plant).
    realtime : bool
        Run the emulators under SCHED_FIFO where permitted (`EmulatorRig`).

    Returns
    -------
    plant : AngelaaHardware
        Ready to `start` (or started).
    rig : controller.hw.emulators.EmulatorRig
        The emulators: ``rig.inject(device, kind, ...)`` for faults, ``rig.query(device)`` for
        ground truth, ``rig.stop()`` to end them (after ``plant.stop()``).
    """
    rig = EmulatorRig(walk=walk, knee_locked_deg=knee_locked_deg, process=process,
                      realtime=realtime, physics=physics).start()
    plant = AngelaaHardware(rig.profile, supervise=supervise,
                            on_stop=rig.stop if stop_rig_with_plant else None)
    if start:
        try:
            plant.start()
        except BaseException:
            rig.stop()
            raise
    return plant, rig


def measure_torque_step(plant: AngelaaHardware, step_nm: float = 20.0, hold_s: float = 0.5) -> dict:
    """Drive a started plant through a torque step at 1 kHz and measure how the SEA loop tracks it.

    Zero torque for 0.2 s, then ``step_nm`` for ``hold_s``. Timing is the caller's clock
    (sleep-paced, not real-time grade); the numbers are counts and torques, not jitter.

    Returns
    -------
    dict with ``overshoot``, ``steady_error_nm`` (median over the last half of the hold),
    ``watchdog_trips`` (board watchdog trips seen: the host paused > 10 ms, the step is void),
    ``rise_ticks`` (ticks to 90 % of the step), ``rms_nm`` and ``max_abs_nm`` (tracking error
    against the previous demand, from the step on), ``ticks``.
    """
    cmd = Command()
    cmd.mode = DriveMode.TORQUE
    trips0 = plant.stats()["watchdog_trips_seen"]
    taus = []
    t_next = time.monotonic()
    n0, n1 = 200, 200 + int(hold_s * 1000)
    for k in range(n1):
        if k == n0:
            plant.torque_tracking(reset=True)
        f = plant.read()
        taus.append(f.knee_torque_nm)
        cmd.knee_torque_nm = 0.0 if k < n0 else step_nm
        cmd.t_ns = f.t_ns
        plant.write(cmd)
        t_next += 0.001
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    after = [t for t in taus[n0:] if t == t]
    tail = sorted(after[len(after) // 2:])
    rise = next((i for i, t in enumerate(after) if abs(t) >= 0.9 * abs(step_nm)), -1)
    tr = plant.torque_tracking()
    return {"step_nm": step_nm, "overshoot": (max(after, key=abs) / step_nm - 1.0) if after else math.nan,
            "steady_error_nm": (tail[len(tail) // 2] - step_nm) if tail else math.nan,
            "watchdog_trips": plant.stats()["watchdog_trips_seen"] - trips0,
            "rise_ticks": rise, "rms_nm": tr["rms_nm"], "max_abs_nm": tr["max_abs_nm"], "ticks": n1}
