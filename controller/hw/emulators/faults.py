"""Faults injected into an emulated device, and the fault state every device shares."""

from __future__ import annotations

import dataclasses
import random
from abc import ABC, abstractmethod
from typing import Any

from ..profile import IMU_NAMES

FAULT_KINDS = ("drop", "bad_checksum", "wrong_length", "stall", "stuck", "garbage", "unplug", "jitter")


@dataclasses.dataclass(frozen=True)
class Fault:
    """A fault to inject into one device.

    Attributes
    ----------
    kind : str
        One of ``FAULT_KINDS``.
    count : int
        Frames (drop, bad_checksum, wrong_length), bytes (garbage) or the largest delay in ms
        (jitter).
    duration_s : float
        Length of a stall, stuck or jitter period, or time until re-plug (0: stay unplugged), s.
    """

    kind: str
    count: int = 1
    duration_s: float = 0.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {self.kind!r}; use one of {FAULT_KINDS}")


def parse_faults(spec: str) -> list[tuple[float, str, Fault]]:
    """Parse ``device:kind[:count[:duration_s]][@t_s],...`` into (t_s, device, Fault).

    Example: ``board:stall:1:0.05@5,thigh_right:garbage:200@8`` stalls the board for 50 ms
    five seconds after start and sends 200 garbage bytes on the right thigh IMU at 8 s.
    """
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        item, _, at = item.partition("@")
        parts = item.split(":")
        if len(parts) < 2:
            raise ValueError(f"fault {item!r}: write device:kind[:count[:duration_s]][@t_s]")
        if parts[0] != "board" and parts[0] not in IMU_NAMES:
            raise ValueError(f"fault {item!r}: device must be board or one of {', '.join(IMU_NAMES)}")
        try:
            count = int(parts[2]) if len(parts) > 2 else 1
            dur = float(parts[3]) if len(parts) > 3 else 0.0
            t_s = float(at) if at else 0.0
        except ValueError:
            raise ValueError(f"fault {item!r}: count is an integer, duration_s and t_s are seconds") from None
        out.append((t_s, parts[0], Fault(parts[1], count, dur)))
    return sorted(out, key=lambda x: x[0])


class Device(ABC):
    """An emulated device as the rig drives it (`boot`, `feed`, `tick`, `state`), and the fault state all share."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.drop = 0
        self.bad_checksum = 0
        self.wrong_length = 0
        self.stall_until = 0.0
        self.stuck_until = 0.0
        self.garbage = 0
        self.jitter_until = 0.0
        self.jitter_ms = 0
        self.sent = 0
        self.dropped = 0

    @abstractmethod
    def boot(self, now: float) -> None:
        """Power-on state at rig time ``now``, s (also after a re-plug)."""

    @abstractmethod
    def feed(self, data: bytes, now: float) -> bytes | None:
        """Bytes from the host; the replies due at once, if any."""

    @abstractmethod
    def tick(self, now: float) -> bytes:
        """Advance to ``now`` and return the bytes to send."""

    @abstractmethod
    def state(self) -> dict[str, Any]:
        """Ground truth for tests."""

    def inject(self, fault: Fault, now: float) -> None:
        k = fault.kind
        if k == "drop":
            self.drop += fault.count
        elif k == "bad_checksum":
            self.bad_checksum += fault.count
        elif k == "wrong_length":
            self.wrong_length += fault.count
        elif k == "stall":
            self.stall_until = now + fault.duration_s
        elif k == "stuck":
            self.stuck_until = now + fault.duration_s
        elif k == "garbage":
            self.garbage += fault.count
        elif k == "jitter":
            self.jitter_until = now + fault.duration_s
            self.jitter_ms = fault.count

    def pending_faults(self) -> int:
        """Frames (and garbage bytes) of injected faults not yet sent."""
        return self.drop + self.bad_checksum + self.wrong_length + self.garbage

    def _emit(self, pkt: bytes, corrupt_at: int) -> bytes:
        """Apply the pending per-frame faults to one outgoing frame."""
        if self.drop:
            self.drop -= 1
            self.dropped += 1
            return b""
        if self.bad_checksum:
            self.bad_checksum -= 1
            b = bytearray(pkt)
            b[corrupt_at] ^= 0x5A if b[corrupt_at] ^ 0x5A else 0x33
            pkt = bytes(b)
        out = pkt
        if self.garbage:
            out = bytes(self.rng.getrandbits(8) for _ in range(self.garbage)) + out
            self.garbage = 0
        self.sent += 1
        return out
