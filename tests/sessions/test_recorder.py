"""Recording files and the recorder process: CRC'd blocks, torn tails, SIGKILL mid-trial, restart."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from controller.law.frames import Command, SensorFrame
from controller.runtime.ipc import RECORD_DTYPE, RingWriter, Segment
from sessions.recorder import trial_complete
from sessions.recording import (
    FILE_DTYPE,
    RecordingError,
    RecordingWriter,
    has_end_marker,
    read_recording,
    recording_path,
)

ROOT = Path(__file__).resolve().parents[2]


def _records(first: int, n: int, trial_id: int = 7) -> np.ndarray:
    r = np.zeros(n, RECORD_DTYPE)
    r["tick"] = np.arange(first, first + n)
    r["trial_id"] = trial_id
    r["knee_angle_deg"] = np.sin(r["tick"] * 0.01)
    return r


def test_round_trip_and_end_marker(tmp_path):
    w = RecordingWriter(tmp_path / "t.ktrec", 7, {"label": "x"})
    for k in range(5):
        w.append(_records(k * 50, 50))
        w.sync()
    w.end()
    rec = read_recording(tmp_path / "t.ktrec")
    assert rec.complete and rec.torn_tail_bytes == 0 and rec.blocks == 6
    assert has_end_marker(tmp_path / "t.ktrec")
    data = (tmp_path / "t.ktrec").read_bytes()
    (tmp_path / "cut").write_bytes(data[:-1])
    (tmp_path / "flip").write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert not has_end_marker(tmp_path / "cut") and not has_end_marker(tmp_path / "flip")
    assert rec.meta["trial_id"] == 7 and rec.meta["label"] == "x"
    assert np.array_equal(rec.records["tick"], np.arange(250))
    assert np.array_equal(rec.records["knee_angle_deg"], np.sin(np.arange(250) * 0.01))
    assert rec.records.dtype == FILE_DTYPE


@pytest.mark.parametrize("cut", [1, 7, 23, 24, 25, 400, 1223])
def test_torn_tail_keeps_every_earlier_block(tmp_path, cut):
    path = tmp_path / "t.ktrec"
    w = RecordingWriter(path, 7)
    w.append(_records(0, 100))
    w.append(_records(100, 100))
    w.close()
    whole = path.read_bytes()
    path.write_bytes(whole[:-cut])
    rec = read_recording(path)
    assert not rec.complete
    assert rec.torn_tail_bytes > 0 and rec.torn_reason
    assert np.array_equal(rec.records["tick"], np.arange(100))  # the first block, intact


def test_a_flipped_byte_in_the_last_block_is_detected(tmp_path):
    path = tmp_path / "t.ktrec"
    w = RecordingWriter(path, 7)
    w.append(_records(0, 100))
    w.append(_records(100, 100))
    w.close()
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x40
    path.write_bytes(bytes(data))
    rec = read_recording(path)
    assert rec.torn_reason == "a block fails its CRC"
    assert len(rec.records) == 100


def test_reopen_cuts_the_torn_tail_and_continues_without_duplicates(tmp_path):
    path = tmp_path / "t.ktrec"
    w = RecordingWriter(path, 7)
    w.append(_records(0, 100))
    w.append(_records(100, 100))
    w.close()
    path.write_bytes(path.read_bytes()[:-10])
    w = RecordingWriter(path, 7)
    assert w.last_tick == 99
    w.append(_records(50, 200))   # overlaps what is there: only ticks > 99 are kept
    w.end()
    rec = read_recording(path)
    assert rec.complete and rec.torn_tail_bytes == 0
    assert np.array_equal(rec.records["tick"], np.arange(250))


def test_not_a_recording_is_refused(tmp_path):
    (tmp_path / "x").write_bytes(b"hello")
    with pytest.raises(RecordingError, match="not a kneetune recording"):
        read_recording(tmp_path / "x")


class TickWriter(threading.Thread):
    """Publishes one record per ms, tagged with ``trial_id`` while that is non-zero."""

    def __init__(self, seg: Segment):
        super().__init__(daemon=True)
        self.w = RingWriter(seg)
        self.trial_id = 0
        self.tick = 0
        self.stop = threading.Event()

    def run(self) -> None:
        f, c = SensorFrame(), Command()
        t0 = time.monotonic()
        while not self.stop.is_set():
            while self.tick < (time.monotonic() - t0) * 1000:
                f.t_ns = self.tick * 1_000_000
                f.knee_angle_deg = float(self.tick % 1000) * 0.1
                self.w.publish(self.tick, f, c, 0, 1, self.trial_id, 0, 1_000_000, 1000, 0)
                self.tick += 1
            time.sleep(0.0005)


def _spawn_recorder(seg: Segment, data_dir: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "sessions.recorder", "--shm", seg.name, "--data-dir",
                             str(data_dir)], env=env, stderr=subprocess.DEVNULL)


def _wait(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def _check_contiguous(rec) -> None:
    ticks = rec.records["tick"]
    assert np.array_equal(ticks, np.arange(ticks[0], ticks[0] + len(ticks))), "a gap in the recording"
    assert np.allclose(rec.records["knee_angle_deg"], (ticks % 1000) * 0.1)


def test_sigkilled_recorder_loses_at_most_100_ms_and_a_restart_fills_the_gap(tmp_path):
    seg = Segment.create(n_slots=1 << 15)
    writer = TickWriter(seg)
    writer.start()
    rec_proc = _spawn_recorder(seg, tmp_path)
    path = recording_path(tmp_path, 42)
    try:
        assert _wait(lambda: (tmp_path / "recordings" / "recorder.json").exists(), 30), "recorder did not start"
        writer.trial_id = 42
        first_tick = writer.tick
        time.sleep(1.5)
        tick_at_kill = writer.tick
        rec_proc.send_signal(signal.SIGKILL)
        rec_proc.wait()
        rec = read_recording(path)
        assert not rec.complete
        _check_contiguous(rec)
        assert rec.records["tick"][0] <= first_tick + 1
        assert rec.records["tick"][-1] >= tick_at_kill - 100, (
            f"lost {tick_at_kill - rec.records['tick'][-1]} ms of records")
        time.sleep(0.5)   # the trial goes on while no recorder runs
        rec_proc = _spawn_recorder(seg, tmp_path)
        assert _wait(lambda: read_recording(path).records["tick"][-1] > writer.tick - 200, 30)
        writer.trial_id = 0
        stop_tick = writer.tick
        assert _wait(lambda: trial_complete(tmp_path, 42), 5), "no end marker after the trial stopped"
        rec = read_recording(path)
        _check_contiguous(rec)   # the restart read the gap back from the ring
        assert rec.records["tick"][-1] >= stop_tick - 5 and rec.lost_total == 0
    finally:
        rec_proc.kill()
        rec_proc.wait()
        writer.stop.set()
        writer.join()
        seg.close()
        seg.unlink()


def test_a_disk_error_keeps_the_records_pending_until_the_disk_takes_them(tmp_path, monkeypatch, capsys):
    from sessions import recorder as recorder_mod

    seg = Segment.create(n_slots=1 << 12)
    try:
        w = RingWriter(seg)
        f, c = SensorFrame(), Command()
        rec = recorder_mod.Recorder(seg, tmp_path)

        def publish(first, n, trial):
            for t in range(first, first + n):
                f.knee_angle_deg = float(t % 1000) * 0.1
                w.publish(t, f, c, 0, 1, trial, 0, 1_000_000, 1000, 0)

        real_append = RecordingWriter.append
        failures = {"left": 2}

        def flaky(self, records, lost=0):
            if failures["left"]:
                failures["left"] -= 1
                raise OSError(28, "No space left on device")
            return real_append(self, records, lost)

        monkeypatch.setattr(RecordingWriter, "append", flaky)
        publish(0, 100, 5)
        assert rec.poll() == 0 and rec.pending[5] == 100
        publish(100, 100, 5)
        assert rec.poll() == 0 and rec.pending[5] == 200
        publish(200, 50, 5)
        publish(250, 10, 0)     # the trial stops while its records are still pending
        rec.poll()
        assert rec.pending == {} and "No space left" in capsys.readouterr().err
        rec.poll()
        r = read_recording(recording_path(tmp_path, 5))
        assert r.complete and np.array_equal(r.records["tick"], np.arange(250))
    finally:
        seg.close()
        seg.unlink()


def test_controller_stalls_are_the_ticks_later_than_the_threshold():
    from controller.runtime.ipc import RECORD_DTYPE
    from sessions.recording import controller_stalls

    r = np.zeros(6, RECORD_DTYPE)
    r["period_ns"] = [1_000_000, 1_000_000, 3_000_000_000, 1_000_000, 50_000_000, 51_000_000]
    r["t_ns"] = np.cumsum(r["period_ns"])
    # the 50 ms period is not over the threshold; a stall starts at the tick before it
    stalls = controller_stalls(r, 0.05)
    assert [x for st in stalls for x in st] == pytest.approx([0.001, 3.0, 3.052, 0.051])
    assert controller_stalls(r, 5.0) == [] and controller_stalls(r[:1], 0.0) == []
