"""The recorder against a disk that refuses writes: every error path keeps the records and retries,
and what a file misses is counted exactly (missed deadlines are not lost samples).

The disk errors here are raised by replacing the writer's system calls (a short ``write``, a
failing ``fsync``, ENOSPC on the end marker, on the status file, on the file header); the whole
system against a really full filesystem is `tests/system/test_disk_full.py`.
"""

from __future__ import annotations

import contextlib
import errno
import os

import numpy as np
import pytest

from controller.law.frames import Command, SensorFrame
from controller.runtime.ipc import RECORD_DTYPE, RingWriter, Segment
from sessions import recorder as recorder_mod
from sessions import recording as recording_mod
from sessions.recording import RecordingWriter, count_missing, read_recording, recording_path

ENOSPC = OSError(errno.ENOSPC, "No space left on device")


@pytest.fixture
def ring():
    seg = Segment.create(n_slots=1 << 12)
    w = RingWriter(seg)
    f, c = SensorFrame(), Command()
    state = {"overruns": 0}

    def publish(ticks, trial: int, skipped: int = 0) -> None:
        state["overruns"] += skipped     # the controller skipped these deadlines just before
        for t in ticks:
            f.knee_angle_deg = float(t % 1000) * 0.1
            w.publish(int(t), f, c, 0, 1, trial, 0, 1_000_000, 1000, state["overruns"])

    yield seg, publish
    seg.close()
    seg.unlink()


def _file_records(n: int, first: int = 0, overruns: int = 0) -> np.ndarray:
    r = np.zeros(n, RECORD_DTYPE)
    r["tick"] = np.arange(first, first + n)
    r["overruns"] = overruns
    return r


def test_missed_deadlines_are_not_lost_samples():
    # ticks 0-99, then 4 deadlines missed, then 104-199: nothing is lost
    a, b = _file_records(100), _file_records(96, first=104, overruns=4)
    assert count_missing(np.concatenate([a, b])) == (4, 0)
    # ticks 0-99, 4 deadlines missed, 6 samples lost, then 110-199
    b = _file_records(90, first=110, overruns=4)
    assert count_missing(np.concatenate([a, b])) == (4, 6)


def test_a_recorder_restart_over_missed_deadlines_reports_nothing_lost(tmp_path, ring):
    seg, publish = ring
    rec = recorder_mod.Recorder(seg, tmp_path)
    publish(range(0, 500), 3)
    rec.poll()
    # the recorder is killed here (never closed): a new one starts from the oldest record in the ring
    publish(range(504, 900), 3, skipped=4)
    again = recorder_mod.Recorder(seg, tmp_path)
    publish(range(900, 920), 0)
    again.poll()
    again.poll()
    r = read_recording(recording_path(tmp_path, 3))
    assert r.complete and len(r.records) == 896
    assert (r.missed_deadlines, r.lost_total) == (4, 0)


def test_a_short_write_is_cut_off_and_the_block_written_again(tmp_path, ring, monkeypatch):
    seg, publish = ring
    rec = recorder_mod.Recorder(seg, tmp_path)
    publish(range(0, 100), 5)
    rec.poll()
    path = recording_path(tmp_path, 5)
    size = path.stat().st_size
    real_write = os.write
    calls = {"n": 0}

    def half(fd, data):
        calls["n"] += 1
        return real_write(fd, data[:len(data) // 2]) if calls["n"] == 1 else real_write(fd, data)

    monkeypatch.setattr(recording_mod.os, "write", half)
    publish(range(100, 200), 5)
    assert rec.poll() == 0 and rec.pending[5] == 100
    assert path.stat().st_size == size            # the half block is not left in the file
    publish(range(200, 260), 0)
    rec.poll()
    r = read_recording(path)
    assert r.complete and r.torn_tail_bytes == 0 and np.array_equal(r.records["tick"], np.arange(200))


def test_a_failed_fsync_writes_the_unsynced_blocks_again(tmp_path, ring, monkeypatch):
    seg, publish = ring
    rec = recorder_mod.Recorder(seg, tmp_path)
    publish(range(0, 100), 6)
    rec.poll()
    real_fsync = os.fsync
    left = {"n": 1}

    def flaky(fd):
        if left["n"]:
            left["n"] -= 1
            raise OSError(errno.EIO, "Input/output error")
        return real_fsync(fd)

    monkeypatch.setattr(recording_mod.os, "fsync", flaky)
    publish(range(100, 150), 6)
    rec.poll()
    assert rec.pending[6] == 50                   # given back: written again at the next period
    publish(range(150, 170), 0)
    rec.poll()
    r = read_recording(recording_path(tmp_path, 6))
    assert r.complete and np.array_equal(r.records["tick"], np.arange(150))


def test_a_failed_fsync_that_cannot_even_cut_the_file_reopens_it_and_loses_nothing(tmp_path, ring, monkeypatch):
    seg, publish = ring
    rec = recorder_mod.Recorder(seg, tmp_path)
    publish(range(0, 100), 7)
    rec.poll()
    real_fsync, real_truncate = os.fsync, os.ftruncate
    fail = {"fsync": 1, "truncate": 1}

    def flaky_fsync(fd):
        if fail["fsync"]:
            fail["fsync"] -= 1
            raise OSError(errno.EIO, "Input/output error")
        return real_fsync(fd)

    def flaky_truncate(fd, n):
        if fail["truncate"]:
            fail["truncate"] -= 1
            raise OSError(errno.EIO, "Input/output error")
        return real_truncate(fd, n)

    monkeypatch.setattr(recording_mod.os, "fsync", flaky_fsync)
    monkeypatch.setattr(recording_mod.os, "ftruncate", flaky_truncate)
    publish(range(100, 150), 7)
    rec.poll()
    assert rec.trials[7].writer is None and rec.pending[7] == 50
    publish(range(150, 170), 0)
    rec.poll()
    r = read_recording(recording_path(tmp_path, 7))
    assert r.complete and np.array_equal(r.records["tick"], np.arange(150))


def test_the_end_marker_the_header_and_the_status_are_retried(tmp_path, ring, monkeypatch):
    seg, publish = ring
    rec = recorder_mod.Recorder(seg, tmp_path)
    real_block = RecordingWriter._write_block
    refuse = {"on": True}

    def full_disk(self, data):
        if refuse["on"]:
            raise ENOSPC
        return real_block(self, data)

    monkeypatch.setattr(RecordingWriter, "_write_block", full_disk)
    publish(range(0, 80), 8)
    rec.poll()                                    # the file header cannot be written: no file, all pending
    assert not recording_path(tmp_path, 8).exists() and rec.pending[8] == 80
    monkeypatch.setattr(type(rec.data_dir), "write_text", lambda *a, **k: (_ for _ in ()).throw(ENOSPC))
    rec.write_status()                            # skipped, the recorder lives on
    monkeypatch.undo()
    monkeypatch.setattr(RecordingWriter, "_write_block", full_disk)
    refuse["on"] = False
    rec.poll()
    refuse["on"] = True
    publish(range(80, 100), 0)                    # the trial stops while the end marker cannot be written
    rec.poll()
    assert 8 in rec.trials and rec.trials[8].ending
    refuse["on"] = False
    rec.poll()
    r = read_recording(recording_path(tmp_path, 8))
    assert r.complete and np.array_equal(r.records["tick"], np.arange(80))


def test_beyond_the_memory_bound_the_oldest_records_go_and_are_noted_as_a_disk_gap(tmp_path, ring, monkeypatch):
    seg, publish = ring
    monkeypatch.setattr(recorder_mod, "PENDING_MAX", 300)
    rec = recorder_mod.Recorder(seg, tmp_path)
    publish(range(0, 100), 9)
    rec.poll()
    real_append = RecordingWriter.append
    refuse = {"on": True}

    def full_disk(self, records, lost=0):
        if refuse["on"]:
            raise ENOSPC
        return real_append(self, records, lost)

    monkeypatch.setattr(RecordingWriter, "append", full_disk)
    for first in range(100, 600, 100):
        publish(range(first, first + 100), 9)
        rec.poll()
    assert rec.pending[9] == 300 and rec.trials[9].dropped == 200
    refuse["on"] = False
    publish(range(600, 610), 0)
    rec.poll()
    r = read_recording(recording_path(tmp_path, 9))
    assert r.complete and len(r.records) == 400
    assert r.lost_total == 200 and r.lost_by_reason == {"ring": 0, "disk": 200, "unexplained": 0}
    assert r.missed_deadlines == 0


def test_console_output_to_a_full_disk_never_raises(monkeypatch):
    # /dev/full answers every write with ENOSPC, as a log file on a full disk does: a console line that
    # raised would end the supervisor (and with it the server and the controller)
    from server import supervisor
    from server.accounts import Accounts
    from server.auth import SetupToken, announce_setup
    from server.routes.commands import warn
    from sessions.store import Store

    full = open("/dev/full", "w")  # noqa: SIM115 (its close fails too: the text stays buffered)
    try:
        with pytest.raises(OSError):
            print("x", file=full, flush=True)
        monkeypatch.setattr("sys.stderr", full)
        monkeypatch.setattr("sys.stdout", full)
        supervisor._say("the recorder exited with code 1; restarting it")
        supervisor._tell("dashboard at http://127.0.0.1:8000/")
        recorder_mod._warn("cannot write")
        warn("audit entry stays pending")
        assert announce_setup(Accounts(Store(":memory:")), SetupToken(), "127.0.0.1", 8000).startswith("http://")
    finally:
        monkeypatch.undo()
        with contextlib.suppress(OSError):
            full.close()


def test_on_a_really_full_disk_the_status_still_says_the_recorder_lives(tmp_path, ring):
    import time

    from server.routes.status import recorder_status
    from tests.support.disk import fill, small_tmpfs

    seg, _ = ring
    with small_tmpfs(tmp_path, "1m") as mnt:
        rec = recorder_mod.Recorder(seg, mnt)
        rec.write_status()
        first = recorder_mod.read_status(mnt)
        fill(mnt / "filler")
        time.sleep(1.1)
        rec.polls += 1                      # new content that cannot be written
        rec.write_status()
        st = recorder_mod.read_status(mnt)
        assert st["content_at"] == first["content_at"] and st["at"] >= first["at"] + 1.0
        assert st["polls"] == first["polls"]                   # the content is the last one written
        assert recorder_status(mnt)["alive"] is True
