"""A corrupted recording (docs/safety.md, hazard H8): fuzzed files, and a recorder that meets one.

`tests/sessions/test_recorder.py` covers torn tails and a flipped byte at fixed places; here hypothesis
flips, inserts, deletes and truncates bytes anywhere in a real recording file and checks that
reading it never raises anything but `RecordingError` (for a damaged file header), never
returns a record that was not written, in order, and never loses a block that lies wholly
before the first damaged byte. Then a real recorder process is started over a trial whose file
has a cut header (a power loss just after the file was created): it must go on recording that
trial and every other one, and keep the damaged bytes for inspection.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.runtime.ipc import RECORD_DTYPE, Segment
from sessions.recording import _BLOCK, RecordingError, RecordingWriter, read_recording, recording_path
from tests.sessions.test_recorder import TickWriter

ROOT = Path(__file__).resolve().parents[2]
BLOCK_RECORDS = 40
BLOCKS = 6


def _original(tmp: Path) -> tuple[bytes, np.ndarray, int]:
    """A recording of BLOCKS blocks; its bytes, its records and where its first block starts."""
    path = tmp / "orig.ktrec"
    if path.exists():
        path.unlink()
    w = RecordingWriter(path, 9)
    recs = np.zeros(BLOCKS * BLOCK_RECORDS, RECORD_DTYPE)
    recs["tick"] = np.arange(len(recs))
    recs["trial_id"] = 9
    recs["knee_angle_deg"] = np.sin(recs["tick"] * 0.1)
    for b in range(BLOCKS):
        w.append(recs[b * BLOCK_RECORDS:(b + 1) * BLOCK_RECORDS])
    w.end()
    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 8)
    return data, read_recording(path).records, 16 + n   # magic, length, JSON, CRC


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["flip", "insert", "delete", "truncate"]),
                          st.integers(0, 1 << 20), st.integers(1, 255)), min_size=1, max_size=4))
def test_fuzzed_recordings_read_back_only_what_was_written(tmp_path_factory, mutations):
    tmp = tmp_path_factory.mktemp("fuzzrec")
    data, original, header_len = _original(tmp)
    block_bytes = (len(data) - header_len - _BLOCK.size) // BLOCKS
    buf = bytearray(data)
    first_damage = len(buf)
    for kind, pos, val in mutations:
        i = pos % (len(buf) + 1)
        first_damage = min(first_damage, i)
        if kind == "insert":
            buf.insert(i, val)
        elif kind == "truncate":
            del buf[i:]
        elif i < len(buf):
            if kind == "flip":
                buf[i] ^= val
            else:
                del buf[i]
    path = tmp / "fuzzed.ktrec"
    path.write_bytes(bytes(buf))
    try:
        rec = read_recording(path)
    except RecordingError:
        assert first_damage < header_len, "a damaged block made the whole file unreadable"
        return
    got = rec.records
    n = len(got)
    assert n <= len(original) and n % BLOCK_RECORDS == 0
    for name in original.dtype.names:
        assert np.array_equal(got[name], original[name][:n], equal_nan=True), name
    if first_damage >= header_len:
        intact_blocks = min(BLOCKS, (first_damage - header_len) // block_bytes)
        assert n >= intact_blocks * BLOCK_RECORDS, "an intact block before the damage was lost"


def test_a_recorder_meeting_a_cut_header_records_on_and_keeps_the_damaged_bytes(tmp_path):
    seg = Segment.create(n_slots=1 << 14)
    writer = TickWriter(seg)
    writer.start()
    damaged = recording_path(tmp_path, 31)
    damaged.parent.mkdir(parents=True)
    header = _original(tmp_path)[0][:30]   # the file header, cut
    damaged.write_bytes(header)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "sessions.recorder", "--shm", seg.name, "--data-dir",
                             str(tmp_path)], env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not (tmp_path / "recordings" / "recorder.json").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        writer.trial_id = 31
        time.sleep(1.0)
        writer.trial_id = 32
        time.sleep(1.0)
        writer.trial_id = 0
        time.sleep(0.5)
        assert proc.poll() is None, f"the recorder died: {proc.stderr.read()[-2000:]}"
        for tid in (31, 32):
            rec = read_recording(recording_path(tmp_path, tid))
            assert rec.complete and len(rec.records) > 500, tid
        kept = [p for p in damaged.parent.iterdir() if p.name.startswith(damaged.name) and p != damaged]
        assert len(kept) == 1 and kept[0].read_bytes() == header
    finally:
        proc.kill()
        proc.wait()
        writer.stop.set()
        writer.join()
        seg.close()
        seg.unlink()
