"""A small tmpfs to fill up (needs ``mount -t tmpfs``: root) and the filler that fills it."""

from __future__ import annotations

import errno
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def small_tmpfs(where: Path, size: str = "48m") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``where/disk``; skips the test, saying why, where mounting is refused."""
    mnt = where / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True,
                       text=True)
    if r.returncode:
        pytest.skip(f"a tmpfs cannot be mounted here ({r.stderr.strip()}): run as root for the disk-full test")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(path: Path) -> int:
    """Write ``path`` until the filesystem refuses even one byte; returns the bytes written."""
    n = 0
    with open(path, "wb", buffering=0) as f:
        for size in (1 << 20, 1 << 12, 1):
            block = b"\0" * size
            while True:
                try:
                    w = f.write(block)
                except OSError as exc:
                    assert exc.errno == errno.ENOSPC
                    break
                n += w
                if w < size:
                    break
    return n
