"""Chaos: SIGKILL the server, the recorder and the controller, in turn, during one recorded trial.

One real ``kneetune serve --hardware PROFILE`` drives the emulated ANGELAA board and six IMUs
(`controller.hw.emulators.EmulatorRig`, in a process of this test, on real ptys: it outlives the
controller the way a real board does). A therapist sets a gain through the API and a trial is
started through the controller's mailbox, so the recorder writes every tick. Then, in order:

1. **server** SIGKILLed: the controller keeps running with the parameters it had (same
   schedule version and gains in its segment, every tick tagged with the trial, the board
   still commanded and in torque mode in most ticks: a loaded machine may delay a sample and
   give a few ticks of safe damping, as designed); the supervisor restarts the server, whose API shows the same gains
   and accepts the session cookie from before (sessions live in SQLite).
2. **recorder** SIGKILLed: the supervisor restarts it; every record in the file before the kill
   is in the file afterwards, bit for bit, and the file has no hole but the loop's own missed
   deadlines (each counted as an overrun in the records themselves).
3. **controller** SIGKILLed: the board, no longer commanded, trips its watchdog and goes to
   passive damping (mode 1, never free: mode 0); the dashboard reports the controller died;
   every record the controller published is in the recording (compared with the ring, which
   outlives the controller); a gain change is refused (409) and audited as not applied.

The tests depend on running in this order (pytest keeps file order); assertions are on states,
counts and records, never on timing.
"""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from controller.hw.emulators import EmulatorRig, emulated_profile
from controller.hw.profile import save_profile
from controller.runtime.ipc import MailboxClient, RingReader, Segment
from server.accounts import Accounts
from server.auth import hash_password
from sessions.recording import read_recording, recording_path
from sessions.store import open_store
from tests.support.procs import alive, proc_stat
from tests.support.serve import PASSWORD, free_port

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
TRIAL_ID = 4242
K_SET = 3.3   # state 1 stiffness the therapist sets before the chaos (Table I default differs)


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError, httpx.HTTPError):
            v = pred()
            if v:
                return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _child(parent: int, module: str) -> int | None:
    for d in glob.glob("/proc/[0-9]*"):
        st = proc_stat(int(d[6:]))
        if st is None or st[0] == "Z" or int(st[1]) != parent:
            continue
        with contextlib.suppress(OSError):
            if f"-m {module}" in Path(d, "cmdline").read_bytes().replace(b"\0", b" ").decode():
                return int(d[6:])
    return None


def _same(a: np.ndarray, b: np.ndarray) -> list[str]:
    """Fields in which two record arrays differ (NaN equals NaN: an unmeasured value stays unmeasured)."""
    if len(a) != len(b):
        return ["(length)"]
    return [n for n in a.dtype.names if not np.array_equal(a[n], b[n], equal_nan=True)]


class System:
    """The emulated board, ``kneetune serve --hardware`` on it, a logged-in therapist and the segment."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        (tmp / "ports").mkdir()
        # a real board does not stall when the host is busy: the rig runs under SCHED_FIFO where permitted
        self.rig = EmulatorRig(emulated_profile(tmp / "ports"), walk=True, process=True, realtime=True).start()
        save_profile(self.rig.profile, tmp / "profile.json")
        self.data = tmp / "data"
        store = open_store(self.data)
        Accounts(store).add_user("therapist", "therapist", hash_password(PASSWORD))
        store.close()
        self.port = free_port()
        self.log_path = tmp / "serve.log"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        env.pop("KNEETUNE_PLANT_FACTORY", None)
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "server.cli", "serve", "--hardware", str(tmp / "profile.json"),
                 "--port", str(self.port), "--viser-port", str(free_port()), "--data-dir", str(self.data)],
                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True)
        _wait(lambda: "dashboard at" in self.log() or self.proc.poll() is not None, 150, "kneetune serve")
        assert self.proc.poll() is None, self.log()
        self.pid = self.proc.pid
        (name,) = glob.glob(f"/dev/shm/kneetune-{self.pid}-*")
        self.seg = Segment.attach(os.path.basename(name))
        self.reader = RingReader(self.seg, "latest")
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=10)
        r = self.http.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD})
        r.raise_for_status()
        self.http.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        _wait(lambda: self.http.get("/api/status").json()["controller"]["running"], 60, "the controller")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def pid_of(self, module: str) -> int | None:
        return _child(self.pid, module)

    def ticks(self) -> int:
        return self.reader.counters()["ticks"]

    def applied(self) -> dict:
        """The configuration the controller published in its segment (no server involved)."""
        return self.reader.config()["config"]

    def mailbox(self, command: dict) -> None:
        mb = MailboxClient(self.seg)
        try:
            mb.send(command, 5.0).raise_if_refused()
        finally:
            mb.close()

    def recording(self):
        return read_recording(recording_path(self.data, TRIAL_ID))

    def close(self) -> None:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.pid, signal.SIGKILL)
                self.proc.wait()
        for module in ("controller.runtime.process", "server.process", "sessions.recorder"):
            pid = self.pid_of(module)
            if pid:
                os.kill(pid, signal.SIGKILL)
        del self.reader
        self.seg.close()
        self.rig.stop()


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    s = System(tmp_path_factory.mktemp("chaos"))
    try:
        g = s.http.get("/api/gains").json()
        r = s.http.put("/api/gains", headers={"If-Match": str(g["version"])},
                       json={"schedule": {"state1": {"K": K_SET}}, "reason": "before the chaos"})
        assert r.status_code == 200, r.text
        s.version = r.json()["version"]
        _wait(lambda: s.applied()["schedule"]["version"] == s.version, 10, "the new gains in the segment")
        s.mailbox({"op": "trial_start", "trial_id": TRIAL_ID, "label": "chaos"})
        _wait(lambda: len(s.recording().records) > 500, 30, "the recorder to write the trial")
        _wait(lambda: s.rig.query("board")["mode"] == 2, 20, "the board in torque mode")
        yield s
    finally:
        s.close()


def test_server_killed_the_controller_keeps_its_parameters_and_the_board(system):
    s = system
    server = s.pid_of("server.process")
    cookie = dict(s.http.cookies)
    board = s.rig.query("board")
    before = s.ticks()
    os.kill(server, signal.SIGKILL)
    _wait(lambda: not alive(server), 10, "the server to die")
    # while no server exists
    _wait(lambda: s.ticks() > before + 1000, 30, "the loop to tick on")
    cfg = s.applied()
    assert cfg["schedule"]["version"] == s.version
    assert cfg["schedule"]["state1"]["K"] == K_SET
    now = s.rig.query("board")
    assert now["commands"] > board["commands"] + 500   # the controller goes on commanding the board
    latest = s.reader.latest(s.ticks() - before)
    assert (latest["trial_id"] == TRIAL_ID).all() and (latest["schedule_version"] == s.version).all()
    from controller.law.safety import describe
    modes = np.bincount(latest["mode"], minlength=3).tolist()
    events = describe(int(np.bitwise_or.reduce(latest["safety_events"])))
    assert modes[2] > 0.5 * len(latest), (modes, events, board, now)
    # the restarted server serves the same parameters to the same (SQLite-kept) session
    new = _wait(lambda: (p := s.pid_of("server.process")) and p != server and p, 30, "a new server")
    assert "restarting the server" in s.log()
    with httpx.Client(base_url=s.http.base_url, cookies=cookie, timeout=10) as c:
        g = _wait(lambda: (r := c.get("/api/gains")).status_code == 200 and r.json(), 60, "the new server")
    assert g["version"] == s.version and g["schedule"]["state1"]["K"] == K_SET
    assert alive(new)


def test_recorder_killed_nothing_recorded_before_is_lost(system):
    s = system
    recorder = s.pid_of("sessions.recorder")
    assert recorder
    before = s.recording()
    assert len(before.records) > 0
    os.kill(recorder, signal.SIGKILL)
    _wait(lambda: not alive(recorder), 10, "the recorder to die")
    tick_at_kill = int(s.reader.latest(1)["tick"][-1])
    _wait(lambda: (p := s.pid_of("sessions.recorder")) and p != recorder, 30, "a restarted recorder")
    _wait(lambda: int(s.recording().records["tick"][-1]) > tick_at_kill + 2000, 30,
          "the restarted recorder to write past the kill")
    after = s.recording()
    n = len(before.records)
    assert _same(after.records[:n], before.records) == [], "records written before the kill changed"
    ticks = after.records["tick"]
    missing = int(ticks[-1] - ticks[0] + 1 - ticks.size)
    overruns = int(after.records["overruns"][-1] - after.records["overruns"][0])
    assert missing == overruns, f"{missing} ticks missing, {overruns} of them missed deadlines"
    assert (np.diff(ticks) > 0).all() and after.lost_total == 0 and after.torn_tail_bytes == 0


def test_controller_killed_the_board_goes_to_passive_damping_and_the_recording_is_whole(system):
    s = system
    controller = s.pid_of("controller.runtime.process")
    board = _wait(lambda: (b := s.rig.query("board"))["mode"] == 2 and b, 10, "the board in torque mode")
    os.kill(controller, signal.SIGKILL)
    _wait(lambda: not alive(controller), 10, "the controller to die")
    st = _wait(lambda: (b := s.rig.query("board"))["mode"] != 2 and b, 10, "the board to leave torque mode")
    assert st["mode"] == 1, "passive damping, not a free joint"
    assert st["tripped"] and st["watchdog_trips"] >= board["watchdog_trips"] + 1   # its own watchdog did it
    time.sleep(0.2)
    assert s.rig.query("board")["mode"] == 1   # and it stays there: nobody re-arms it
    status = _wait(lambda: (b := s.http.get("/api/status").json())["controller"]["lifecycle"] == "died" and b,
                   15, "the dashboard to report the dead controller")
    assert status["controller"]["running"] is False
    assert "THE CONTROLLER STOPPED (killed by SIGKILL)" in s.log()
    assert s.pid_of("controller.runtime.process") is None   # not restarted under the patient
    # every record the controller published before it died reaches the recording
    ring = s.reader.latest(s.seg.n_slots)
    ring = ring[ring["trial_id"] == TRIAL_ID]
    last = int(ring["tick"][-1])
    _wait(lambda: int(s.recording().records["tick"][-1]) == last, 10, "the recorder to write the last tick")
    rec = s.recording()
    tail = rec.records[np.isin(rec.records["tick"], ring["tick"])]
    assert len(tail) == len(ring) > 1000
    assert _same(tail, ring) == []
    assert not rec.complete and rec.torn_tail_bytes == 0 and rec.lost_total == 0
    # a change cannot be believed applied: refused and audited so
    g = s.http.get("/api/gains").json()
    r = s.http.put("/api/gains", headers={"If-Match": str(g["version"])},
                   json={"schedule": {"state1": {"K": 2.5}}, "reason": "after the controller died"})
    assert r.status_code in (409, 503), r.text
    if r.status_code == 409:
        entry = s.http.get("/api/audit", params={"action": "gains"}).json()[0]
        assert entry["applied"] is False and entry["reason"] == "after the controller died"
