"""Free space on the data disk: the dashboard warns below a threshold, a trial needs a minimum.

A trial writes 208 B per tick (26 fields of 8 bytes) at 1 kHz: 12.5 MB a minute, 750 MB an hour.
The default warning at 2 GB leaves about 2.5 h of recording; below the minimum a trial needs
(default 200 MB, about 16 min of recording plus room for the store and its log) no trial starts.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Bytes one recorded second takes (26 eight-byte fields at 1 kHz).
RECORDING_BYTES_PER_S = 208_000


def free_bytes(path: str | Path) -> int:
    """Bytes an unprivileged process can still write on the filesystem holding ``path``."""
    p = Path(path)
    while not p.exists() and p != p.parent:   # a data directory not made yet: its nearest parent
        p = p.parent
    st = os.statvfs(p)
    return int(st.f_bavail * st.f_frsize)


def disk_status(path: str | Path, warn_below_bytes: int, trial_min_bytes: int) -> dict:
    """The ``disk`` object of ``GET /api/status``.

    Returns
    -------
    dict
        ``{"free_bytes", "warn_below_bytes", "trial_min_bytes", "low"}``; ``low`` is true below
        ``warn_below_bytes``.
    """
    free = free_bytes(path)
    return {"free_bytes": free, "warn_below_bytes": int(warn_below_bytes), "trial_min_bytes": int(trial_min_bytes),
            "low": free < warn_below_bytes}


def too_full_for_a_trial(path: str | Path, trial_min_bytes: int) -> str | None:
    """Why no trial may start now (the disk is below ``trial_min_bytes``), or None."""
    free = free_bytes(path)
    if free >= trial_min_bytes:
        return None
    return (f"the data disk has {free / 1e6:.0f} MB free, a trial needs at least {trial_min_bytes / 1e6:.0f} MB "
            f"(about {trial_min_bytes / RECORDING_BYTES_PER_S / 60:.0f} min of recording): free space on the disk "
            "holding the data directory (copy old recordings elsewhere), then start the trial")
