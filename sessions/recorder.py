"""The recorder process: every 1 kHz record of a running trial to disk, crash-safe.

Started by `server.supervisor` as ``python -m sessions.recorder --shm NAME --data-dir DIR``,
beside (never inside) the controller and the server: a crash of either leaves it running, and
a crash of the recorder touches neither. It is a plain `controller.runtime.ipc.RingReader`: the
controller tags each tick's record with the running trial's id (``trial_start`` /
``trial_stop`` in the mailbox), and every ``period_s`` (50 ms) the recorder appends the new
records of each trial to ``<data_dir>/recordings/trial-NNNNNN.ktrec`` as one CRC'd block and
fsyncs it (`sessions.recording`), so a SIGKILL of any process loses at most the last period.
When the records stop carrying a trial's id it writes the end marker.

A restarted recorder starts from the oldest record still in the ring (32 s), reopens the
files of trials without an end marker and continues after their last tick: a restart within
the ring's span loses nothing. ``<data_dir>/recordings/recorder.json`` tells the server what
it is doing (written about once a second, atomically).

No disk error ends the recorder (a full disk, a failing fsync): the records wait in memory, up
to `PENDING_MAX` per trial, and are retried every period (`Recorder`); what it had to give up is
noted in the file, so `sessions.recording.read_recording` can say what is missing and why.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.logs import configure, fields, logger
from controller.runtime.ipc import RingReader, Segment

from .recording import RecordingWriter, has_end_marker, recording_path

if TYPE_CHECKING:
    from controller.runtime.ipc import Batch

#: Poll, write and fsync period, s (the issue allows at most 100 ms of loss).
PERIOD_S = 0.05
STATUS_NAME = "recorder.json"
#: Records kept in memory per trial while its file cannot be written (2 min at 1 kHz, 25 MB).
PENDING_MAX = 120_000
#: The same warning is printed at most once in this many seconds.
WARN_EVERY_S = 10.0

log = logger("recorder")


def _warn(msg: str) -> None:
    """A warning on the console (never raises: the log may be a file on the very disk that is full)."""
    log.warning(msg)


#: A gap note waiting for the disk: ("gap", after_tick, records, reason).
_Gap = tuple[str, int, int, str]


@dataclass
class _Trial:
    """One trial the recorder writes: its file and what waits for the disk, oldest first."""

    writer: RecordingWriter | None = None
    pending: deque[np.ndarray | _Gap] = field(default_factory=deque)   # records, or a gap note
    pending_records: int = 0
    dropped: int = 0          # records given up to keep `PENDING_MAX` (noted as disk gaps)
    ending: bool = False      # its records stopped: write the end marker once the rest is written


class Recorder:
    """Ring -> recording files. `poll` does one period's work; `run` loops it.

    Every disk error (data, gap note, end marker, fsync, file creation, status file) keeps the
    records in memory, oldest first, and is retried the next period; a trial's backlog is
    capped at `PENDING_MAX` records, and what is given up is noted in the file as a disk gap.

    Parameters
    ----------
    seg : Segment
    data_dir : Path
    """

    def __init__(self, seg: Segment, data_dir: str | Path):
        self.data_dir = Path(data_dir)
        self.reader = RingReader(seg, start="oldest")
        self.trials: dict[int, _Trial] = {}
        self.finished: set[int] = set()
        self.polls = 0
        self.records = 0
        self.disk_error = ""
        self._stop = False
        self._status_at = 0.0
        self._warned: dict[str, float] = {}

    def _warn(self, msg: str, event: str, trial: int | None = None) -> None:
        """`_warn`, at most once per `WARN_EVERY_S` for one ``event`` of one trial (both in the line's fields)."""
        now = time.monotonic()
        key = f"{event} {trial}"
        if now - self._warned.get(key, -WARN_EVERY_S) >= WARN_EVERY_S:
            self._warned[key] = now
            _warn(f"{msg}  {fields(event=event, trial='-' if trial is None else trial)}")

    @property
    def pending(self) -> dict[int, int]:
        """Records waiting for the disk, by trial id (trials with none are left out)."""
        return {t: tr.pending_records for t, tr in self.trials.items() if tr.pending_records}

    def _trial(self, tid: int) -> _Trial | None:
        tr = self.trials.get(tid)
        if tr is None and tid in self.finished and not recording_path(self.data_dir, tid).exists():
            self.finished.discard(tid)   # the id was given again (a new store): a new trial
        if tr is None and tid not in self.finished:
            tr = self.trials[tid] = _Trial()
        return tr

    def _open(self, tid: int, tr: _Trial) -> RecordingWriter | None:
        if tr.writer is None:
            w = RecordingWriter(recording_path(self.data_dir, tid), tid)
            if w.ended:  # stopped and closed in an earlier run
                w.close()
                self.trials.pop(tid, None)
                self.finished.add(tid)
                return None
            tr.writer = w
        return tr.writer

    def _queue(self, tid: int, item: np.ndarray | _Gap) -> None:
        tr = self._trial(tid)
        if tr is None:
            return
        tr.pending.append(item)
        if not isinstance(item, tuple):
            tr.pending_records += len(item)
        while tr.pending_records > PENDING_MAX:   # give up the oldest records: a disk gap, noted in the file
            idx, head = next((i, x) for i, x in enumerate(tr.pending) if not isinstance(x, tuple))
            cut = min(tr.pending_records - PENDING_MAX, len(head))
            if cut < len(head):
                tr.pending[idx] = head[cut:]
            else:
                del tr.pending[idx]
            prev = tr.pending[idx - 1] if idx else None
            if prev is not None and prev[3] == "disk":
                tr.pending[idx - 1] = ("gap", prev[1], prev[2] + cut, "disk")
            else:
                tr.pending.insert(idx, ("gap", int(head["tick"][0]) - 1, cut, "disk"))
            tr.pending_records -= cut
            tr.dropped += cut

    def _drain(self, tid: int, tr: _Trial) -> int:
        """Write what waits for ``tid``, oldest first, until the disk refuses; returns records written."""
        n = 0
        try:
            if tr.pending:
                w = self._open(tid, tr)
                if w is None:
                    return 0
                while tr.pending:
                    item = tr.pending[0]
                    if isinstance(item, tuple):
                        _, after, count, reason = item
                        w.note_gap(after, count, reason)
                    else:
                        n += w.append(item)
                        tr.pending_records -= len(item)
                    tr.pending.popleft()
            self.disk_error = ""
        except OSError as exc:
            self.disk_error = str(exc)
            self._warn(f"trial {tid}: cannot write {tr.pending_records} records ({exc}); they wait in memory "
                       f"(up to {PENDING_MAX // 1000} s) and are retried every {PERIOD_S * 1000:.0f} ms",
                       "write", tid)
        return n

    def poll(self) -> int:
        """Read the ring, append and fsync; returns the records written."""
        self._take(self.reader.read_new())
        n = sum(self._drain(tid, tr) for tid, tr in list(self.trials.items()))
        for tid, tr in list(self.trials.items()):
            if tr.writer is None:
                continue
            back = self._sync(tid, tr, tr.writer)
            if back is not None:
                n -= back
            elif tr.ending and not tr.pending:
                self._end(tid, tr.writer)
        self.polls += 1
        self.records += n
        return n

    def _take(self, batch: Batch) -> None:
        """Queue a ring batch's records (and a gap note for what the ring lost) per trial; mark ended trials."""
        recs = batch.records
        if not len(recs):
            return
        tids = recs["trial_id"]
        last = int(tids[-1])
        if batch.lost and last > 0 and last in self.trials:   # (not the catch-up of a restarted recorder)
            first = recs[tids == last]
            self._queue(last, ("gap", int(first["tick"][0]) - batch.lost - 1, batch.lost, "ring"))
        for tid in np.unique(tids[tids > 0]).tolist():
            self._queue(tid, recs[tids == tid])
        for tid, tr in self.trials.items():
            if tid != last:
                tr.ending = True

    def _sync(self, tid: int, tr: _Trial, writer: RecordingWriter) -> int | None:
        """fsync a trial's file: None if done, else the records put back in its queue to write again."""
        try:
            writer.sync()
        except OSError as exc:   # the unsynced pages may be gone: write them again
            self._warn(f"trial {tid}: fsync failed ({exc}); writing the last blocks again", "sync", tid)
            back = writer.unsynced_records()
            try:
                writer.rollback()
            except OSError:   # reopened at the next write: what the file still has is skipped then
                with contextlib.suppress(OSError):
                    writer.close()
                tr.writer = None
            if len(back):
                tr.pending.appendleft(back)
                tr.pending_records += len(back)
            return len(back)
        return None

    def _end(self, tid: int, writer: RecordingWriter) -> None:
        """Write the end marker of a trial that stopped and has nothing left to write."""
        try:
            writer.end()
        except OSError as exc:
            self._warn(f"trial {tid}: cannot write the end marker yet ({exc}); retrying", "end", tid)
            return
        del self.trials[tid]
        self.finished.add(tid)

    def write_status(self) -> None:
        """Publish what is open to ``recordings/recorder.json`` (atomic replace). A full disk keeps the last file
        and only renews its modification time, which `read_status` reads as the recorder's heartbeat."""
        path = self.data_dir / "recordings" / STATUS_NAME
        doc = {"pid": os.getpid(), "at": time.time(), "polls": self.polls, "records": self.records,
               "lost_in_reader": self.reader.lost_total, "disk_error": self.disk_error,
               "open": {str(t): {"records": tr.writer.records_written if tr.writer else 0,
                                 "pending": tr.pending_records, "dropped": tr.dropped}
                        for t, tr in self.trials.items()}}
        tmp = path.with_suffix(".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(doc))
            os.replace(tmp, path)
        except OSError as exc:
            self._warn(f"cannot write {path.name} ({exc})", "status")
            with contextlib.suppress(OSError):
                tmp.unlink()
            with contextlib.suppress(OSError):   # a full disk still takes a new time: the recorder lives
                os.utime(path)

    def stop(self) -> None:
        """End `run` after the current period (safe from a signal handler)."""
        self._stop = True

    def run(self, period_s: float = PERIOD_S) -> None:
        """Poll every ``period_s`` until `stop`; files of running trials are closed without end marker."""
        next_t = time.monotonic()
        try:
            while not self._stop:
                self.poll()
                now = time.monotonic()
                if now - self._status_at >= 1.0:
                    self.write_status()
                    self._status_at = now
                next_t += period_s
                if next_t < now:   # fell behind (e.g. a slow disk): no catch-up burst
                    next_t = now
                time.sleep(max(0.0, next_t - time.monotonic()))
            self.poll()
        finally:
            for tid, tr in self.trials.items():
                if tr.pending_records:
                    _warn(f"trial {tid}: stopping with {tr.pending_records} records the disk did not take")
                if tr.writer is not None:
                    with contextlib.suppress(OSError):
                        tr.writer.close()
            self.trials.clear()


def trial_complete(data_dir: str | Path, trial_id: int) -> bool:
    """True when the recorder has written the end marker of ``trial_id``."""
    return has_end_marker(recording_path(data_dir, trial_id))


def read_status(data_dir: str | Path) -> dict[str, Any] | None:
    """The recorder's latest status (None if it never wrote one).

    ``at`` is the later of the written time and the file's modification time (renewed while a full disk
    refuses the new content); ``content_at`` is when the content was written.
    """
    path = Path(data_dir) / "recordings" / STATUS_NAME
    try:
        doc = json.loads(path.read_text())
        mtime = path.stat().st_mtime
    except (OSError, ValueError):
        return None
    if isinstance(doc, dict):
        doc["content_at"] = doc.get("at", 0)
        doc["at"] = max(doc.get("at", 0), mtime)
    return doc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sessions.recorder",
                                description="kneetune recorder process (started by kneetune serve)")
    p.add_argument("--shm", required=True, help="name of the shared-memory segment")
    p.add_argument("--data-dir", required=True)
    p.add_argument("--period-ms", type=float, default=PERIOD_S * 1000, help="write and fsync period, ms (<= 100)")
    p.add_argument("--parent-pid", type=int)
    args = p.parse_args(argv)
    if not 1 <= args.period_ms <= 100:
        p.error("--period-ms must be between 1 and 100")
    if args.parent_pid is not None:
        from controller.runtime.process import die_with_parent
        die_with_parent(args.parent_pid)
    configure()
    rec = Recorder(Segment.attach(args.shm), args.data_dir)
    signal.signal(signal.SIGTERM, lambda *_: rec.stop())
    signal.signal(signal.SIGINT, lambda *_: rec.stop())
    _warn(f"writing trials to {Path(args.data_dir) / 'recordings'}")
    rec.run(args.period_ms / 1000)
    return 0


if __name__ == "__main__":
    sys.exit(main())
