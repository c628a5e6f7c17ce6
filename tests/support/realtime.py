"""Shared set-up of the hardware tests that run a 1 kHz host loop against the emulators."""

from __future__ import annotations

import contextlib
import gc
import os

#: SCHED_FIFO priority of the test's host loop: above the emulators (10), as in production
#: the controller loop (50) sits above everything else; low enough to stay polite.
HOST_PRIORITY = 20


@contextlib.contextmanager
def host_realtime():
    """Run the calling thread like the controller loop: SCHED_FIFO where permitted (else
    nice -10), and no garbage-collector pauses; restore everything afterwards.

    On a busy shared machine a normal-priority Python loop is paused for tens of ms, past
    the board's 10 ms watchdog; production runs under SCHED_FIFO (controller.runtime.loop).
    """
    policy = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(HOST_PRIORITY))
    except OSError:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, -10)
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
