"""`Reconnector`: the thread that reopens the plant's lost ports, never the tick.

Every period it reopens the knee board if the tick has lost it (``fd < 0``) and replaces every
IMU that is down or dead by a freshly configured one. It works on the plant's own board link,
IMU list and counters, so the tick sees a reopened port at its next read.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import serial

from ..errors import PlantError
from .board_link import BoardLink
from .yost import YostSensor


class Reconnector:
    """Reopens lost ports every ``period_s`` on a daemon thread, between `start` and `stop`.

    Parameters
    ----------
    board : BoardLink
        The plant's board link; reopened in place.
    imus : list of YostSensor
        The plant's IMUs; a reconnected IMU replaces its entry.
    imu_last_ts : list of int
        The plant's last sensor timestamp per IMU, us; reset to -1 for a replaced IMU.
    counts : dict
        The plant's counters: ``board_reconnects``, ``reconnect_failures``.
    forget_board_samples : callable
        Called before the board is reopened, to drop what the plant remembers of its samples.
    period_s : float
        Between two passes, s.
    imu_dead_s : float
        The ``dead_s`` of a reconnected IMU, s.
    """

    def __init__(self, board: BoardLink, imus: list[YostSensor], imu_last_ts: list[int], counts: dict[str, int],
                 forget_board_samples: Callable[[], None], *, period_s: float, imu_dead_s: float) -> None:
        self._board = board
        self._imus = imus
        self._imu_last_ts = imu_last_ts
        self._counts = counts
        self._forget_board_samples = forget_board_samples
        self._period_s = period_s
        self._imu_dead_s = imu_dead_s
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._stop_evt.clear()
        self._thread = threading.Thread(target=self._run, daemon=True, name="kneetune-hw-supervisor")
        self._thread.start()

    def stop(self) -> None:
        """Ask the thread to end and wait for it, 2 s at most."""
        self._stop_evt.set()
        t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop_evt.wait(self._period_s):
            try:
                if self._board.fd < 0:
                    self.reconnect_board()
                now = time.monotonic_ns()
                for i, s in enumerate(self._imus):
                    if s.health(now) in ("down", "dead"):
                        self.reconnect_imu(i)
            except Exception:  # the thread must outlive any surprise; it is counted
                self._counts["reconnect_failures"] += 1

    def reconnect_board(self) -> None:
        """Close the board link and try one handshake (0.2 s at most)."""
        b = self._board
        b.close()
        # the tick leaves the board alone while fd < 0, so this is not a race
        self._forget_board_samples()
        try:
            b.open_and_handshake(timeout_s=0.2)
        except PlantError:
            self._counts["reconnect_failures"] += 1
            return
        self._counts["board_reconnects"] += 1

    def reconnect_imu(self, i: int) -> None:
        """Replace IMU ``i`` by a new, configured sensor on its port, keeping its counters."""
        old = self._imus[i]
        old.fd = -1  # the tick stops reading it
        time.sleep(0.005)
        old.close()
        new = YostSensor(old.port, old.baud, old.interval_us, serial_number=old.expected_serial,
                         dead_s=self._imu_dead_s)
        new.stream = old.stream
        new.stalled, new.stuck_events, new.io_errors = old.stalled, old.stuck_events, old.io_errors
        new.reconnects = old.reconnects + 1
        new.t_ns = old.t_ns
        try:
            new.configure()
        except (PlantError, OSError, serial.SerialException):
            new.close()  # stays down; the next period retries
            new.reconnects = old.reconnects
            self._counts["reconnect_failures"] += 1
        self._imu_last_ts[i] = -1
        self._imus[i] = new
