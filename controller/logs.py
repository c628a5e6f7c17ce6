"""Logging of every kneetune process: a named logger per part (``kneetune.supervisor``,
``kneetune.server``, ``kneetune.recorder``, ``kneetune.controller``, ...), one console handler that
never raises, and the server's rotating log file in the data directory.

A process may log where writing fails: the console can be a file on the very disk that is full,
or a pipe whose reader is gone. A lost line must never take the process down (a supervisor that
dies of its own message stops the controller), so both handlers drop what they cannot write.

Lines are ``<time> <LEVEL> <logger>: <message>``; events worth finding later carry ``key=value``
fields (`fields`), e.g. ``event=restart process=recorder exit_code=-9``, so that
``grep 'event=restart' kneetune.log`` finds every restart.
"""

from __future__ import annotations

import contextlib
import logging
import logging.handlers
import sys
from pathlib import Path
from typing import TextIO

ROOT = "kneetune"
#: The server's log file in the data directory, rotated at `LOG_BYTES` with `LOG_BACKUPS` kept.
LOG_NAME = "kneetune.log"
LOG_BYTES = 5_000_000
LOG_BACKUPS = 3
FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%dT%H:%M:%S"


def logger(part: str) -> logging.Logger:
    """The logger of one part of kneetune (``"supervisor"`` -> ``kneetune.supervisor``)."""
    return logging.getLogger(f"{ROOT}.{part}")


def fields(**kv: object) -> str:
    """``key=value`` pairs for a greppable line (a value with a space is quoted)."""
    def one(v: object) -> str:
        s = str(v)
        return f'"{s}"' if (" " in s or not s) else s
    return " ".join(f"{k}={one(v)}" for k, v in kv.items())


class SafeStreamHandler(logging.StreamHandler[TextIO]):
    """A console handler that drops a line it cannot write (ENOSPC, EPIPE, a closed stream)."""

    def handleError(self, record: logging.LogRecord) -> None:
        pass


class ConsoleHandler(SafeStreamHandler):
    """`SafeStreamHandler` on whatever ``sys.stderr`` is when a line is written (a redirected or captured
    console included), as logging's last-resort handler does."""

    def __init__(self) -> None:
        logging.Handler.__init__(self)

    @property
    def stream(self) -> TextIO:  # type: ignore[override]  # logging's own last-resort handler does the same
        return sys.stderr


class SafeRotatingFileHandler(logging.handlers.RotatingFileHandler):
    """The log file, rotated by size; a line or a rotation the disk refuses is dropped."""

    def handleError(self, record: logging.LogRecord) -> None:
        pass


def console(msg: str, stream: TextIO | None = None) -> None:
    """A line for the person at the console only, never in the log file (where to point the browser, the
    one-time setup link); stderr unless ``stream``. Dropped, like a log line, when it cannot be written."""
    with contextlib.suppress(OSError, ValueError):
        print(msg, file=stream if stream is not None else sys.stderr, flush=True)


def configure(log_dir: Path | None = None, level: int = logging.INFO, stream: TextIO | None = None) -> None:
    """Send the ``kneetune`` loggers to the console (stderr unless ``stream``) and, with ``log_dir``, to
    its rotating `LOG_NAME`. Called once per process at start-up; calling it again replaces the handlers."""
    root = logging.getLogger(ROOT)
    for h in list(root.handlers):
        root.removeHandler(h)
        h.close()
    root.setLevel(level)
    root.propagate = False
    formatter = logging.Formatter(FORMAT, DATE_FORMAT)
    console = SafeStreamHandler(stream) if stream is not None else ConsoleHandler()
    console.setFormatter(formatter)
    root.addHandler(console)
    if log_dir is not None:
        try:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            f = SafeRotatingFileHandler(Path(log_dir) / LOG_NAME, maxBytes=LOG_BYTES, backupCount=LOG_BACKUPS,
                                        encoding="utf-8", delay=True)
        except OSError as exc:   # no log file (a full or read-only disk): the console still has every line
            root.warning("no log file in %s (%s)", log_dir, exc)
            return
        f.setFormatter(formatter)
        root.addHandler(f)
