"""Real-time factor of the closed-loop simulation (``kneetune bench sim``): the virtual patient
(the default plant) and, as a second row, the replay walking simulator."""

from __future__ import annotations

import gc
import time

#: What each row measures: the plant and what compiles it.
PLANTS = {"patient": "PatientPlant (MuJoCo mj_step + numba human controller, SEA knee)",
          "replay": "WalkingSim (numba RK4 kernel, cache=True)"}


def _plant(name: str):
    if name == "patient":
        from ..sim.patient import PatientOptions
        from ..sim.patient_frame import PatientPlant

        return PatientPlant(PatientOptions())
    from ..sim.walking import WalkingOptions, WalkingSim

    return WalkingSim(WalkingOptions())


def realtime_factor(seconds: float = 20.0, impedance: str = "neurimp", gain_scale: float = 1.0,
                    plant: str = "patient") -> dict:
    """Run a simulator with the real tick for ``seconds`` of simulated time.

    Each tick is exactly what the 1 kHz loop does with the simulator: ``plant.read()``,
    ``step()``, ``plant.write()``. The numba kernels are compiled (or loaded from their cache)
    and warmed by ``plant.start()`` and 1000 untimed ticks before the measurement.

    Parameters
    ----------
    plant : {"patient", "replay"}
        The virtual patient (`PatientPlant`, what ``kneetune serve --sim`` drives) or the
        replay walking simulator (`WalkingSim`).

    Returns
    -------
    dict
        ``realtime_factor`` (simulated s per wall s), ``simulated_s``, ``wall_s``,
        ``us_per_tick`` and the split into ``plant_us_per_tick`` and ``step_us_per_tick``
        (measured separately on the same trajectory), plus the configuration.
    """
    from .. import law
    from ..law.params import ControllerConfig, GainSchedule
    cfg = law.compile_config(ControllerConfig(schedule=GainSchedule(impedance=impedance), gain_scale=gain_scale))
    name, plant = plant, _plant(plant)
    t0 = time.perf_counter()
    plant.start()
    warm_s = time.perf_counter() - t0
    st = law.TickState(cfg, plant.read().knee_angle_deg)
    step = law.step
    for _ in range(1000):
        st, cmd = step(st, plant.read(), cfg)
        plant.write(cmd)
    plant.reset()
    st = law.TickState(cfg, plant.read().knee_angle_deg)
    n = round(seconds * 1000)
    read, write = plant.read, plant.write
    gc_was = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            st, cmd = step(st, read(), cfg)
            write(cmd)
        wall = time.perf_counter() - t0
        # split: the controller alone on one frame
        f = read()
        t1 = time.perf_counter()
        for _ in range(n // 4):
            step(st, f, cfg)
        step_us = (time.perf_counter() - t1) / (n // 4) * 1e6
    finally:
        if gc_was:
            gc.enable()
    us = wall / n * 1e6
    return {"realtime_factor": round(seconds / wall, 1), "simulated_s": seconds, "wall_s": round(wall, 3),
            "us_per_tick": round(us, 3), "step_us_per_tick": round(step_us, 3),
            "plant_us_per_tick": round(us - step_us, 3), "impedance": impedance, "gain_scale": gain_scale,
            "plant": PLANTS[name], "kernel_warmup_s": round(warm_s, 3),
            "target": ">= 50x" if name == "patient" else ">= 200x"}
