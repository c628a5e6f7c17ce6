"""A pseudo-terminal pair with a stable symlink to its slave, as udev's /dev/serial/by-id."""

from __future__ import annotations

import os
import tty
from pathlib import Path


class Pty:
    """One pty pair with a stable symlink to its slave."""

    def __init__(self, link: Path):
        self.link = link
        self.master = -1
        self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.out = bytearray()
        self.hold_until = 0.0
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        tmp = self.link.with_suffix(".new")
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1
        if self.link.is_symlink():
            self.link.unlink()

    @property
    def plugged(self) -> bool:
        return self.master >= 0
