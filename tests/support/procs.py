"""Processes as Linux's /proc shows them: for tests that watch a server's children come and go."""

from __future__ import annotations

import contextlib
import glob
from pathlib import Path


def proc_stat(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command (state, ppid, pgrp, ...), or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    st = proc_stat(pid)
    return st is not None and st[0] != "Z"


def children(pid: int) -> dict[int, str]:
    """The living children of ``pid``: pid -> command line."""
    out = {}
    for d in glob.glob("/proc/[0-9]*"):
        st = proc_stat(int(d[6:]))
        if st is not None and int(st[1]) == pid and st[0] != "Z":
            with contextlib.suppress(OSError):
                out[int(d[6:])] = Path(d, "cmdline").read_bytes().replace(b"\0", b" ").decode()
    return out


def session_members(sid: int) -> list[int]:
    """The living processes of session ``sid`` (``start_new_session`` children and all they started)."""
    return [int(d[6:]) for d in glob.glob("/proc/[0-9]*")
            if (st := proc_stat(int(d[6:]))) is not None and int(st[3]) == sid and st[0] != "Z"]
