"""The rig: every device on its pty, driven at about 1 kHz in a child process or a thread."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import tempfile
import threading
import time
from pathlib import Path

from ...sea import default_actuator, default_torque_loop
from ..profile import IMU_NAMES, HardwareProfile
from .board import KneeBoardEmulator
from .coupled import PatientGait, SimGait
from .faults import Device, Fault
from .imu import YostEmulator
from .pty import Pty
from .replay import Gait


def emulated_profile(directory: str | Path, *, prosthetic_side: str = "right",
                     knee_offset_counts: int = 12345, knee_direction: int = 1,
                     spring_offset_deg: float = 0.0) -> HardwareProfile:
    """A profile whose ports are the rig's symlinks in ``directory`` (devices need not exist yet)."""
    d = Path(directory)
    imus = {name: {"port": str(d / name), "serial_number": 0x1000 + i}
            for i, name in enumerate(IMU_NAMES)}
    return HardwareProfile.model_validate({
        "name": "emulated", "board_port": str(d / "board"), "imus": imus,
        "prosthetic_side": prosthetic_side,
        "calibration": {"knee_offset_counts": knee_offset_counts, "knee_direction": knee_direction,
                        "spring_offset_deg": spring_offset_deg},
        "actuator": default_actuator().model_dump(), "torque_loop": default_torque_loop().model_dump(),
    })


#: what moves the emulated knee and segments: the virtual patient walking on the actuator's
#: torque ("patient", `PatientGait`), the older walking simulator's leg driven by it ("walking",
#: `SimGait`: the thigh replays Winter's stride), or Winter's recorded stride played back
#: whatever the torque ("replay", `Gait`)
PHYSICS = ("patient", "walking", "replay")


def build_devices(profile: HardwareProfile, walk: bool, knee_locked_deg: float | None,
                  physics: str = "patient") -> dict[str, Device]:
    """The board and the six IMUs of ``profile`` on one physics (`PHYSICS`), by device name."""
    if physics not in PHYSICS:
        raise ValueError(f"unknown physics {physics!r}; use one of {PHYSICS}")
    if physics == "patient" and walk and knee_locked_deg is None:
        gait = PatientGait(profile.prosthetic_side)
    elif physics == "walking" and walk and knee_locked_deg is None:
        gait = SimGait(profile.prosthetic_side)
    else:  # standing and a locked knee are postures, not walking: nothing to simulate
        gait = Gait(walk=walk, knee_locked_deg=knee_locked_deg)
    devs: dict[str, Device] = {"board": KneeBoardEmulator(profile, gait)}
    for i, (name, imu) in enumerate(profile.imus.items()):
        sn = imu.serial_number if imu.serial_number is not None else 0x1000 + i
        devs[name] = YostEmulator(name, gait, serial_number=sn, seed=10 + i)
    return devs


def warm() -> None:
    """Build the devices of every physics once in this process: imports, compiled kernels, models."""
    with tempfile.TemporaryDirectory(prefix="kneetune-emu-") as d:
        profile = emulated_profile(d)
        for physics in PHYSICS:
            build_devices(profile, True, None, physics)


#: Child-process rigs fork from one server process that ran `warm` (``emulators/warm.py``): a
#: rig then starts in about 0.1 s, against about 2 s for a freshly spawned interpreter.
_MP = mp.get_context("forkserver")
_MP.set_forkserver_preload(["controller.hw.emulators.warm"])


def _raise_priority(realtime: bool) -> None:
    # devices are hardware: they should not stall because the host machine is busy
    if realtime:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
            return
    with contextlib.suppress(OSError):
        os.nice(-10)


#: SCHED_FIFO priority of a real-time rig: below the controller loop's (controller.runtime.loop).
REALTIME_PRIORITY = 10


def _rig_loop(profile_json: str, directory: str, walk: bool, knee_locked_deg, conn,
              own_process: bool = False, realtime: bool = False, physics: str = "patient") -> None:
    """Run all devices until told to stop; ``conn`` carries faults, queries and 'stop'."""
    profile = HardwareProfile.model_validate_json(profile_json)
    devs = build_devices(profile, walk, knee_locked_deg, physics)  # compiles before going real-time
    if own_process:
        _raise_priority(realtime)
    rig = _Devices(devs, Path(directory))
    clock = time.monotonic
    t0 = clock()
    for d in devs.values():
        d.boot(0.0)
    conn.send(("ready", {name: os.ttyname(p.slave) for name, p in rig.ptys.items()}))
    next_t = clock()
    try:
        while True:
            while conn.poll():
                msg = conn.recv()
                if msg[0] == "stop":
                    return
                conn.send(("ok", rig.handle(msg, clock() - t0)))
            now = clock() - t0
            rig.replug_due(now)
            for name, dev in devs.items():
                rig.serve(name, dev, now)
            next_t += 0.001
            delay = next_t - clock()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.005:
                next_t = clock()
    finally:
        rig.unplug_all()


class _Devices:
    """The devices of a running rig, their ptys and the pending re-plugs."""

    def __init__(self, devs: dict[str, Device], directory: Path):
        self.devs = devs
        self.ptys = {name: Pty(directory / name) for name in devs}
        self.replug_at: dict[str, float] = {}

    def handle(self, msg: tuple, now: float):
        """Carry out one request of the rig's owner ("fault", "replug", "set", "query"); its reply."""
        kind, name = msg[0], msg[1]
        if kind == "fault":
            fault = msg[2]
            if fault.kind == "unplug":
                self.ptys[name].unplug()
                if fault.duration_s > 0:
                    self.replug_at[name] = now + fault.duration_s
            else:
                self.devs[name].inject(fault, now)
        elif kind == "replug":
            self.replug_at[name] = now
        elif kind == "set":
            setattr(self.devs[name], msg[2], msg[3])
        elif kind == "query":
            st = self.devs[name].state()
            st["plugged"] = self.ptys[name].plugged
            return st
        return None

    def replug_due(self, now: float) -> None:
        """Plug back in, and boot, the devices whose re-plug time has come."""
        for name, t_replug in list(self.replug_at.items()):
            if now >= t_replug:
                del self.replug_at[name]
                if not self.ptys[name].plugged:
                    self.ptys[name].plug()
                    self.devs[name].boot(now)

    def serve(self, name: str, dev: Device, now: float) -> None:
        """One cycle of one device: read the host's bytes, advance, write what is due."""
        p = self.ptys[name]
        if not p.plugged:
            if name == "board":
                dev.advance(now)  # a board on its own power keeps running
            return
        try:
            data = os.read(p.master, 4096)
        except (BlockingIOError, OSError):
            data = b""
        out = (dev.feed(data, now) or b"") if data else b""
        out += dev.tick(now)
        if out:
            p.out += out
        if p.out and now < dev.jitter_until:
            if now < p.hold_until:
                return  # held back: late, not lost
            p.hold_until = now + dev.rng.uniform(0.0, dev.jitter_ms * 1e-3)
        if p.out:
            _write(p)

    def unplug_all(self) -> None:
        for p in self.ptys.values():
            if p.plugged:
                p.unplug()


def _write(p: Pty) -> None:
    try:
        n = os.write(p.master, p.out)
        del p.out[:n]  # a full pty takes part: the rest goes next time
    except BlockingIOError:
        pass
    except OSError:
        p.out.clear()
    if len(p.out) > 65536:  # nobody reads: a real UART drops too
        del p.out[:-4096]


class EmulatorRig:
    """The knee board and six IMUs on ptys, in a child process (default) or a thread.

    Parameters
    ----------
    profile : HardwareProfile or None
        Profile to emulate; by default `emulated_profile` in a fresh temporary directory.
    walk : bool
        Emulate level walking (see ``physics``) or quiet standing.
    knee_locked_deg : float or None
        Lock the knee joint at this angle (the torque loop then works against a fixed joint).
    process : bool
        Run in a child process (keeps the GIL and the core of the controller free).
    realtime : bool
        Run that process under SCHED_FIFO (priority ``REALTIME_PRIORITY``) where permitted,
        else at nice -10: on a busy machine the emulated devices keep their 1 kHz like real
        ones. It sleeps between cycles and needs about a tenth of a core.
    physics : {"patient", "walking", "replay"}
        What moves a walking knee: the virtual patient walking on the actuator's torque
        (`PatientGait`, the default), the older walking simulator's leg driven by it (`SimGait`),
        or Winter's stride played back whatever the torque (`Gait`).

    Use as a context manager, or call `start` / `stop`. `profile` holds the ports to open.
    """

    def __init__(self, profile: HardwareProfile | None = None, *, walk: bool = True,
                 knee_locked_deg: float | None = None, process: bool = True, realtime: bool = False,
                 physics: str = "patient"):
        if physics not in PHYSICS:
            raise ValueError(f"unknown physics {physics!r}; use one of {PHYSICS}")
        self.physics = physics
        self._tmp = None
        if profile is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="kneetune-emu-")
            profile = emulated_profile(self._tmp.name)
        self.profile = profile
        self.directory = str(Path(profile.board_port).parent)
        self.walk = walk
        self.knee_locked_deg = knee_locked_deg
        self.process = process
        self.realtime = realtime
        self._conn = None
        self._worker = None
        self._lock = threading.Lock()
        self.slaves: dict[str, str] = {}

    def start(self, timeout_s: float = 60.0) -> EmulatorRig:
        """Create the ptys and start the devices; return when the ports exist."""
        parent, child = mp.Pipe()
        args = (self.profile.model_dump_json(), self.directory, self.walk, self.knee_locked_deg, child)
        if self.process:
            self._worker = _MP.Process(
                target=_rig_loop, args=(*args, True, self.realtime, self.physics),
                daemon=True, name="kneetune-emulators")
        else:
            self._worker = threading.Thread(target=_rig_loop, args=(*args, False, False, self.physics),
                                            daemon=True, name="kneetune-emulators")
        self._worker.start()
        self._conn = parent
        deadline = time.monotonic() + timeout_s
        while not parent.poll(0.05):
            if not self._worker.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the emulators did not start (see the child's traceback above)")
        _, self.slaves = parent.recv()
        return self

    def _call(self, *msg):
        with self._lock:
            self._conn.send(msg)
            if not self._conn.poll(5.0):
                raise RuntimeError("emulators stopped answering")
            return self._conn.recv()[1]

    def inject(self, device: str, fault: Fault | str, count: int = 1, duration_s: float = 0.0) -> None:
        """Inject a fault into ``device`` ('board' or an IMU position)."""
        if isinstance(fault, str):
            fault = Fault(fault, count, duration_s)
        self._call("fault", device, fault)

    def replug(self, device: str) -> None:
        """Plug an unplugged device back in (a new pty behind the same symlink)."""
        self._call("replug", device)

    def set(self, device: str, attr: str, value) -> None:
        """Set a device attribute (e.g. the board's ``hw_estop``)."""
        self._call("set", device, attr, value)

    def query(self, device: str) -> dict:
        """Ground-truth state of a device (see each emulator's ``state``)."""
        return self._call("query", device)

    def stop(self) -> None:
        """Stop the devices and remove the ptys; idempotent."""
        if self._conn is not None:
            try:
                with self._lock:
                    self._conn.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
            self._conn = None
        w, self._worker = self._worker, None
        if w is not None:
            w.join(timeout=3.0)
            if self.process and w.is_alive():
                w.terminate()
                w.join(timeout=1.0)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> EmulatorRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
