"""``kneetune emulate`` and ``kneetune ports``."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

#: Where ``kneetune emulate`` puts its port symlinks and profile by default; the shipped
#: example profile ``controller/hw/profiles/emulated.json`` points here.
DEFAULT_DIR = "/tmp/kneetune-emulated"


def emulate(args) -> int:
    """Run the emulated board and six IMUs on ptys until Ctrl-C; write the matching profile."""
    from .emulators import EmulatorRig, emulated_profile, parse_faults
    from .profile import save_profile

    try:
        faults = parse_faults(args.faults or "")
    except ValueError as exc:
        print(f"kneetune emulate: {exc}", file=sys.stderr)
        return 2
    d = Path(args.dir)
    d.mkdir(parents=True, exist_ok=True)
    profile = emulated_profile(d)
    path = d / "profile.json"
    save_profile(profile, path)
    physics = args.physics
    rig = EmulatorRig(profile, walk=not args.stand, process=False, physics=physics).start()
    what = "standing" if args.stand else {"patient": "virtual patient", "walking": "walking simulator",
                                          "replay": "replayed stride"}[physics]
    print(f"emulating the knee board and six IMUs ({what}); ports in {d}", flush=True)
    print(f"profile: {path}   (kneetune serve --hardware {path})", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    t0 = time.monotonic()
    try:
        for t_s, device, fault in faults:
            if done.wait(max(0.0, t0 + t_s - time.monotonic())):
                break
            rig.inject(device, fault)
            print(f"{time.monotonic() - t0:7.3f} s  fault {fault.kind} on {device}", flush=True)
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        rig.stop()
    return 0


def ports(args) -> int:
    """List the serial ports with what identifies them (for the hardware profile)."""
    from serial.tools import list_ports

    found = sorted(list_ports.comports(), key=lambda p: p.device)
    if not found:
        print("no serial ports found")
    for p in found:
        ident = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None else "-"
        print(f"{p.device:24s} {ident:10s} serial={p.serial_number or '-':16s} {p.description}")
    return 0
