"""The trial recording file: append-only blocks of 1 kHz records, each with its own CRC-32.

Layout (little-endian)::

    file header   b"KTREC001" | u32 n | n bytes of JSON | u32 crc32(JSON)
    block         b"KTB1" | u32 kind | u32 n_records | u32 payload_bytes | i64 lost_total
                  | u32 crc32(the 20 bytes before it and the payload) | payload

The JSON header names the fields and their formats (``FIELDS`` of `controller.runtime.ipc`), the trial
id and the creation time, so a file reads without this version of kneetune. The payload is
``n_records`` packed records (8 bytes per field, no padding). ``kind`` 0 is data, 1 is the
end marker written when the trial stopped (a file without it was cut by a crash), 2 a gap
note: ``n_records`` 0 and a JSON payload ``{"after_tick", "records", "reason"}`` saying that
the recorder dropped ``records`` samples after tick ``after_tick`` and why (``"ring"``: it fell
behind the ring; ``"disk"``: the disk refused them longer than the recorder could hold them).
``lost_total`` in a block header counts the ring records the recorder never saw (informational).

What is missing is counted from the records themselves, exactly: ``tick`` numbers the 1 ms
schedule and ``overruns`` counts the controller's missed deadlines, so between two records
``tick`` gap - 1 ticks are absent, ``overruns`` difference of them were never executed (missed
deadlines: no sample exists) and the rest are samples lost (`Recording.lost_total`).

The writer appends whole blocks, checks that each ``write`` took the whole block (a full disk
may take part of it: the part is cut off again and the block retried later) and `sync` fsyncs
the file; the reader keeps every block up to the first one that is short or fails its CRC (a
torn tail) and says so: a crash can only tear the last block, so everything before it stays
intact.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.runtime.ipc import FIELDS, RECORD_DTYPE

MAGIC = b"KTREC001"
BLOCK_MAGIC = b"KTB1"
_BLOCK = struct.Struct("<4sIIIqI")   # magic, kind, n_records, payload_bytes, lost_total, crc
KIND_DATA = 0
KIND_END = 1
KIND_GAP = 2
#: Why samples can be missing from a file (`Recording.lost_by_reason`).
GAP_REASONS = ("ring", "disk", "unexplained")

#: Packed record of a file written by this version.
FILE_DTYPE = np.dtype([(name, "<i8" if code == "q" else "<f8") for name, code, _ in FIELDS])


class RecordingError(Exception):
    """The file is not a kneetune recording (its header is missing or damaged)."""


def pack(records: np.ndarray) -> np.ndarray:
    """Ring records (`RECORD_DTYPE`) as packed file records (`FILE_DTYPE`)."""
    out = np.empty(len(records), FILE_DTYPE)
    for name in FILE_DTYPE.names or ():
        out[name] = records[name]
    return out


def _header_bytes(meta: dict[str, Any]) -> bytes:
    data = json.dumps(meta, sort_keys=True).encode()
    return MAGIC + struct.pack("<I", len(data)) + data + struct.pack("<I", zlib.crc32(data))


def _block(kind: int, payload: bytes, n: int, lost_total: int) -> bytes:
    head = struct.pack("<4sIIIq", BLOCK_MAGIC, kind, n, len(payload), lost_total)
    return head + struct.pack("<I", zlib.crc32(payload, zlib.crc32(head))) + payload


class RecordingWriter:
    """Appends blocks to one trial's file.

    Opening an existing file (a recorder restarted mid-trial) keeps its intact blocks, cuts a
    torn tail and continues after its last record; `last_tick` tells which ticks it has. A file
    whose header is damaged is renamed ``<name>.damaged-<ns>`` and a new file is started.

    Every write that fails, or takes only part of a block, raises `OSError` with the file cut
    back to its last whole block, so the same records can be appended again. Records appended
    since the last successful `sync` are kept until then (`unsynced_records`) and written again
    after a failed one (`rollback`).

    Parameters
    ----------
    path : Path
    trial_id : int
    meta : dict
        Extra header fields for a new file (e.g. the trial label).
    """

    def __init__(self, path: str | Path, trial_id: int, meta: dict[str, Any] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.trial_id = trial_id
        self.records_written = 0
        self.lost_total = 0
        self.last_tick = -1
        self.ended = False
        self._fd = -1
        self._unsynced: list[np.ndarray] = []
        rec = None
        if self.path.exists() and self.path.stat().st_size > 0:
            try:
                rec = read_recording(self.path)
            except RecordingError:   # a damaged file header (e.g. cut by a power loss): keep its bytes, start anew
                os.replace(self.path, self.path.with_name(f"{self.path.name}.damaged-{time.time_ns()}"))
        if rec is not None:
            self.records_written = len(rec.records)
            self.lost_total = rec.recorder_lost
            self.last_tick = int(rec.records["tick"][-1]) if len(rec.records) else -1
            self.ended = rec.complete
            self._fd = os.open(self.path, os.O_WRONLY)
            os.ftruncate(self._fd, rec.valid_bytes)
            os.lseek(self._fd, rec.valid_bytes, os.SEEK_SET)
            os.fsync(self._fd)
            self._pos = rec.valid_bytes
        else:
            doc = {"format": "kneetune recording", "version": 2, "trial_id": trial_id,   # 2: gap notes
                   "created_at": time.time(), "rate_hz": 1000,
                   "fields": [{"name": n, "format": "<i8" if c == "q" else "<f8", "unit": u} for n, c, u in FIELDS],
                   **(meta or {})}
            # the header is written beside the file and renamed into place: a reader never meets the file
            # without its header (the descriptor follows the file through the rename)
            new = self.path.with_name(f"{self.path.name}.new")
            self._fd = os.open(new, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o640)
            self._pos = 0
            try:
                self._write_block(_header_bytes(doc))
                os.fsync(self._fd)
                os.replace(new, self.path)
                _fsync_dir(self.path.parent)
            except OSError:   # a full disk: no half-made file is left to be read as damaged
                os.close(self._fd)
                self._fd = -1
                new.unlink(missing_ok=True)
                raise
        self._synced = (self._pos, self.records_written, self.last_tick)

    def _write_block(self, data: bytes) -> None:
        # One block, whole or not at all: a short write is cut off again and reported as ENOSPC.
        try:
            n = os.write(self._fd, data)
        except OSError:
            self._cut()
            raise
        if n != len(data):
            self._cut()
            raise OSError(errno.ENOSPC, f"short write ({n} of {len(data)} bytes); the part was cut off again")
        self._pos += n

    def _cut(self) -> None:
        os.ftruncate(self._fd, self._pos)
        os.lseek(self._fd, self._pos, os.SEEK_SET)

    def append(self, records: np.ndarray, lost: int = 0) -> int:
        """Append ring or file records newer than `last_tick` as one block; returns how many.

        Raises `OSError` (the file cut back to its last whole block) if the disk refused them.
        """
        if self.ended:
            return 0
        if len(records) and int(records["tick"][0]) <= self.last_tick:
            records = records[records["tick"] > self.last_tick]
        if not len(records):
            self.lost_total += lost
            return 0
        packed = records if records.dtype == FILE_DTYPE else pack(records)
        self._write_block(_block(KIND_DATA, packed.tobytes(), len(packed), self.lost_total + lost))
        self.lost_total += lost
        self.records_written += len(packed)
        self.last_tick = int(packed["tick"][-1])
        self._unsynced.append(packed)
        return len(packed)

    def note_gap(self, after_tick: int, records: int, reason: str) -> None:
        """Write a gap note: ``records`` samples after ``after_tick`` were dropped, and why."""
        payload = json.dumps({"after_tick": int(after_tick), "records": int(records), "reason": reason}).encode()
        self._write_block(_block(KIND_GAP, payload, 0, self.lost_total))

    def sync(self) -> None:
        """fsync: every appended block is on disk when this returns (`OSError` if not: see `rollback`)."""
        os.fsync(self._fd)
        self._synced = (self._pos, self.records_written, self.last_tick)
        self._unsynced.clear()

    def unsynced_records(self) -> np.ndarray:
        """The records appended since the last successful `sync` (file records)."""
        return np.concatenate(self._unsynced) if self._unsynced else np.empty(0, FILE_DTYPE)

    def rollback(self) -> None:
        """After a failed `sync`: cut the file back to the last synced block (`OSError` if it cannot).

        The kernel may have dropped the pages after it, so `unsynced_records` are written again
        rather than trusted.
        """
        self._pos, self.records_written, self.last_tick = self._synced
        self._unsynced.clear()
        self._cut()

    def end(self) -> None:
        """Write the end marker, fsync and close (`OSError`, still open, if the disk refused)."""
        if not self.ended:
            self._write_block(_block(KIND_END, b"", 0, self.lost_total))
            self.sync()
            self.ended = True
        self.close()

    def close(self) -> None:
        """fsync and close without an end marker (closed even if the fsync fails)."""
        if self._fd >= 0:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = -1


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class Recording:
    """What `read_recording` found.

    Attributes
    ----------
    meta : dict
        The file header.
    records : numpy.ndarray
        Every intact record, oldest first (a structured array named by the header's fields).
    complete : bool
        The end marker is present (the trial was stopped, not cut).
    torn_tail_bytes : int
        Bytes after the last intact block (0 for a clean file); ``torn_reason`` says why.
    valid_bytes : int
        Length of the intact prefix.
    lost_total : int
        Samples the controller made that are not in the file, counted from ``tick`` and
        ``overruns`` between the first and the last record (missed deadlines are not samples).
    blocks : int
    missed_deadlines : int
        Ticks the controller skipped between the first and the last record (no sample exists).
    lost_by_reason : dict
        ``lost_total`` split by `GAP_REASONS`: ``ring`` and ``disk`` from the recorder's gap
        notes, ``unexplained`` the rest (e.g. a recorder down for longer than the ring holds).
    recorder_lost : int
        The recorder's own count of ring records it never saw (block headers; informational).
    """

    meta: dict[str, Any]
    records: np.ndarray
    complete: bool
    torn_tail_bytes: int
    torn_reason: str
    valid_bytes: int
    lost_total: int
    blocks: int
    missed_deadlines: int = 0
    lost_by_reason: dict[str, int] | None = None
    recorder_lost: int = 0


def _read_header(data: bytes, path: str | Path) -> tuple[dict[str, Any], int]:
    """The file header's JSON and the offset of the first block; `RecordingError` if it is missing or damaged."""
    if len(data) < 12 or data[:8] != MAGIC:
        raise RecordingError(f"{path} is not a kneetune recording (no KTREC001 header)")
    (n,) = struct.unpack_from("<I", data, 8)
    if len(data) < 16 + n:
        raise RecordingError(f"{path}: the file header is cut short")
    hjson = data[12:12 + n]
    (crc,) = struct.unpack_from("<I", data, 12 + n)
    if zlib.crc32(hjson) != crc:
        raise RecordingError(f"{path}: the file header fails its CRC")
    return json.loads(hjson), 16 + n


def read_recording(path: str | Path) -> Recording:
    """Read a recording, recovering from a torn tail (see the module docstring).

    Raises
    ------
    RecordingError
        The file header is missing or fails its CRC.
    """
    data = Path(path).read_bytes()
    meta, pos = _read_header(data, path)
    dtype = np.dtype([(f["name"], f["format"]) for f in meta["fields"]])
    view = memoryview(data)
    chunks, complete, recorder_lost, blocks, reason = [], False, 0, 0, ""
    noted = dict.fromkeys(GAP_REASONS, 0)
    while pos < len(data):
        if len(data) - pos < _BLOCK.size:
            reason = "a block header is cut short"
            break
        magic, kind, nrec, nbytes, lost, crc = _BLOCK.unpack_from(data, pos)
        if magic != BLOCK_MAGIC:
            reason = "bytes that are not a block"
            break
        end = pos + _BLOCK.size + nbytes
        if end > len(data):
            reason = "a block's payload is cut short"
            break
        payload = view[pos + _BLOCK.size:end]
        if zlib.crc32(payload, zlib.crc32(data[pos:pos + _BLOCK.size - 4])) != crc \
                or (kind != KIND_GAP and nbytes != nrec * dtype.itemsize):
            reason = "a block fails its CRC"
            break
        if kind == KIND_DATA:
            chunks.append(payload)
        elif kind == KIND_END:
            complete = True
        elif kind == KIND_GAP:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                gap = json.loads(bytes(payload))
                noted[gap["reason"] if gap["reason"] in noted else "unexplained"] += int(gap["records"])
        recorder_lost = lost
        blocks += 1
        pos = end
    records = np.frombuffer(b"".join(chunks), dtype) if chunks else np.empty(0, dtype)
    missed, lost = count_missing(records)
    by_reason = {"ring": min(noted["ring"], lost)}
    by_reason["disk"] = min(noted["disk"], lost - by_reason["ring"])
    by_reason["unexplained"] = lost - by_reason["ring"] - by_reason["disk"]
    return Recording(meta, records, complete, len(data) - pos, reason, pos, lost, blocks, missed, by_reason,
                     recorder_lost)


def count_missing(records: np.ndarray) -> tuple[int, int]:
    """(missed deadlines, lost samples) between the first and the last of ``records``.

    Ticks absent from the ``tick`` sequence are either missed deadlines (the controller skipped
    them: ``overruns`` counts them) or samples lost on their way to the file.
    """
    if len(records) < 2:
        return 0, 0
    ticks = records["tick"].astype(np.int64)
    absent = int(ticks[-1] - ticks[0] + 1 - len(ticks))
    names = records.dtype.names or ()
    # as Python ints: the unsigned counter restarts with a restarted controller (then it went down)
    missed = int(records["overruns"][-1]) - int(records["overruns"][0]) if "overruns" in names else 0
    missed = max(0, min(missed, absent))
    return missed, absent - missed


def controller_stalls(records: np.ndarray, threshold_s: float) -> list[tuple[float, float]]:
    """The controller's stalls in ``records``: ``(start, duration)`` of each tick that came more than
    ``threshold_s`` after the previous executed one, s (start: seconds from the first sample).

    A stall (the process stopped, starved or swapped out) leaves the knee on its last command for its
    whole duration; the loop's skipped deadlines count it (``overruns``), but only this says how long.
    """
    if len(records) < 2:
        return []
    per = records["period_ns"].astype(np.int64)
    idx = np.flatnonzero(per[1:] > int(threshold_s * 1e9)) + 1
    t = records["t_ns"].astype(np.int64)
    return [(float(t[i - 1] - t[0]) * 1e-9, float(per[i]) * 1e-9) for i in idx]


def has_end_marker(path: str | Path) -> bool:
    """True when the file ends with an intact end block (reads only its last 28 bytes)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16 + _BLOCK.size:
                return False
            f.seek(-_BLOCK.size, os.SEEK_END)
            tail = f.read(_BLOCK.size)
    except OSError:
        return False
    magic, kind, nrec, nbytes, _lost, crc = _BLOCK.unpack(tail)
    return magic == BLOCK_MAGIC and kind == KIND_END and nrec == 0 and nbytes == 0 \
        and zlib.crc32(b"", zlib.crc32(tail[:-4])) == crc


def recording_path(data_dir: str | Path, trial_id: int) -> Path:
    """Where the recorder writes trial ``trial_id``: ``<data_dir>/recordings/trial-000123.ktrec``."""
    return Path(data_dir) / "recordings" / f"trial-{trial_id:06d}.ktrec"


def relative_recording_path(trial_id: int) -> str:
    """`recording_path` relative to the data directory (what the trials table stores)."""
    return f"recordings/trial-{trial_id:06d}.ktrec"


__all__ = ["FILE_DTYPE", "GAP_REASONS", "RECORD_DTYPE", "Recording", "RecordingError", "RecordingWriter",
           "count_missing", "has_end_marker", "pack", "read_recording", "recording_path", "relative_recording_path"]
