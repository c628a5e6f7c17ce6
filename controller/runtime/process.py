"""The controller process: attach the segment, warm up, go real-time, run the loop.

Started by `server.supervisor` as ``python -m controller.runtime.process --shm NAME ...``; it owns the
plant. Its life cycle is published in the segment header (`controller.runtime.ipc.Lifecycle`):
STARTING while the plant starts and the kernels warm, RUNNING once the first deadline is set,
STOPPED after a clean stop (SIGTERM/SIGINT), FAILED with a reason if it could not run.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import importlib
import os
import signal
import sys
from collections.abc import Callable
from types import FrameType
from typing import Literal

from ..errors import PlantError
from ..law.params import ControllerConfig
from ..logs import configure, fields, logger
from .ipc import PLANT_CODES, H, Lifecycle, Segment
from .plant import Plant, PlantCapabilities

log = logger("controller")


def die_with_parent(parent_pid: int | None) -> None:
    """Have the kernel send SIGTERM to this process when its parent exits (Linux)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)  # the parent was gone before the prctl


def make_plant(kind: str, profile: str | None = None, factory: str | None = None, sim_plant: str = "patient",
               subject: Literal["S1", "S2", "A"] = "S1") -> tuple[Plant, ControllerConfig, Callable[[], None]]:
    """Build the plant to drive.

    Parameters
    ----------
    kind : {"sim", "hardware", "hardware-emulated"}
        The simulator (see ``sim_plant``), the ANGELAA hardware, or the hardware plant on the
        device emulators (ptys driven by a child process, with the virtual patient as their
        physics; for benchmarks and rehearsals).
    profile : str or None
        Hardware profile (JSON/TOML path), for ``kind == "hardware"``.
    factory : str or None
        ``module:callable`` returning a plant instead (developers and tests).
    sim_plant : {"patient", "replay"}
        The simulator: the closed-loop virtual patient on MuJoCo
        (`controller.sim.patient_frame.PatientPlant`, the default), or the replay walking simulator
        (`controller.sim.walking.WalkingSim`: the thigh replays Winter's stride on the data's
        clock, so the FSM does not cycle with Table I; kept for comparison).
    subject : str
        The virtual patient's body: ``S1``, ``S2`` or ``A`` (the paper's subjects).

    Returns
    -------
    (plant, ControllerConfig, cleanup)
        The plant, the configuration to start it with (its own, `HasDefaultConfig`, else the
        default), and a callable to run after the plant stopped (it ends the emulators).
    """
    cleanup = _nothing
    plant: Plant
    if factory:
        mod, _, name = factory.partition(":")
        plant = getattr(importlib.import_module(mod), name)()   # the callable named on the command line
    elif kind == "sim" and sim_plant == "replay":
        from ..sim.walking import WalkingSim

        plant = WalkingSim()
    elif kind == "sim":
        if sim_plant != "patient":
            raise ValueError(f"unknown simulator {sim_plant!r}: use patient or replay")
        from ..sim.patient import PatientOptions
        from ..sim.patient_frame import PatientPlant

        plant = PatientPlant(PatientOptions(subject=subject))
    elif kind == "hardware":
        from ..hw.angelaa import AngelaaHardware
        from ..hw.profile import load_profile

        if not profile:
            raise PlantError("the hardware needs a profile: kneetune serve --hardware PROFILE.json")
        plant = AngelaaHardware(load_profile(profile))
    elif kind == "hardware-emulated":
        from ..hw.angelaa import AngelaaHardware
        from ..hw.emulators import EmulatorRig

        # the virtual patient behind the emulated devices, its knee driven by the actuator's torque;
        # started before any real-time set-up: its process must not inherit it
        rig = EmulatorRig().start()
        plant = AngelaaHardware(rig.profile)
        cleanup = rig.stop
    else:
        raise ValueError(f"unknown plant {kind!r}: use sim or hardware")
    defaults = PlantCapabilities.of(plant).defaults
    return plant, (defaults.default_config() if defaults is not None else ControllerConfig()), cleanup


def _nothing() -> None:
    """No clean-up."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m controller.runtime.process",
                                description="kneetune controller process (started by kneetune serve)")
    p.add_argument("--shm", required=True, help="name of the shared-memory segment")
    p.add_argument("--plant", default="sim", choices=["sim", "hardware"])
    p.add_argument("--profile", help="hardware profile (JSON)")
    p.add_argument("--sim-plant", default="patient", choices=["patient", "replay"],
                   help="the simulator: the virtual patient (default) or the replay walking simulator")
    p.add_argument("--subject", default="S1", choices=["S1", "S2", "A"], help="the virtual patient's body")
    p.add_argument("--plant-factory", help=argparse.SUPPRESS)
    p.add_argument("--parent-pid", type=int)
    p.add_argument("--cpu", type=int, default=-1, help="CPU to pin the loop to (-1: the last one)")
    p.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority")
    p.add_argument("--no-rt", action="store_true", help="do not ask for real-time scheduling")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure()
    from . import loop as rt  # heavy imports (numpy, numba kernels) after the cheap checks

    die_with_parent(args.parent_pid)
    seg = Segment.attach(args.shm)
    seg.header[H.WRITER_PID] = os.getpid()
    seg.header[H.PLANT] = PLANT_CODES[args.plant]
    seg.set_state(Lifecycle.STARTING)
    stop_requested: list[int] = []
    lp: rt.Loop | None = None

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop_requested.append(signum)
        if lp is not None:
            lp.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        plant, config, cleanup = make_plant(args.plant, args.profile, args.plant_factory, args.sim_plant,
                                            args.subject)
        try:
            lp = rt.Loop(plant, config, seg)
            lp.start_plant()   # JIT compiles and port opening at normal priority
            lp.warm()
            if stop_requested:
                lp.stop_plant()
                seg.set_state(Lifecycle.STOPPED, 0)
                return 0
            if args.no_rt:
                status = rt.RtStatus(warnings=["real-time scheduling not requested (--no-rt)"])
            else:
                status = rt.enter_realtime(args.priority, args.cpu)
            seg.header[H.RT_FLAGS] = status.flags
            for w in status.warnings:
                log.warning(f"{w}  {fields(event='realtime', granted=bool(status.flags))}")
            rt.freeze_heap()
            lp.run(on_start=lambda: seg.set_state(Lifecycle.RUNNING))
        finally:
            if lp is not None:
                lp.stop_plant()
            cleanup()
    except Exception as exc:
        log.exception(f"the controller failed  {fields(event='failed', error=type(exc).__name__)}")
        seg.set_error(f"{type(exc).__name__}: {exc}")
        seg.set_state(Lifecycle.FAILED, 1)
        return 1
    seg.set_state(Lifecycle.STOPPED, 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
