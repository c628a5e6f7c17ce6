"""What the command lines of the controller share: the refused-usage error, its exit status, a progress bar."""

from __future__ import annotations

import time
from typing import TextIO

#: Exit status of a refused argument or input file: nothing was run.
EXIT_USAGE = 2


class UsageError(ValueError):
    """An argument or an input file is refused; the message says what to fix."""


class ProgressBar:
    """A one-line bar on a terminal: ``progress(fraction)`` with fraction 0..1."""

    WIDTH = 30

    def __init__(self, stream: TextIO, label: str) -> None:
        self.stream = stream
        self.label = label
        self._t0 = time.monotonic()
        self._shown = -1

    def __call__(self, fraction: float, *_ignored: object) -> None:
        n = max(0, min(self.WIDTH, int(fraction * self.WIDTH)))
        pct = int(100 * fraction)
        if pct == self._shown:
            return
        self._shown = pct
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (self.WIDTH - n)}] {pct:3d} % "
                          f"{time.monotonic() - self._t0:5.1f} s")
        self.stream.flush()

    def close(self) -> None:
        """Clear the line."""
        self.stream.write("\r" + " " * (len(self.label) + self.WIDTH + 20) + "\r")
        self.stream.flush()
