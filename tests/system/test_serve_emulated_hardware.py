"""``kneetune serve --hardware <emulated profile>``: live gait in the dashboard, as the simulator gives it.

One real ``kneetune serve --hardware PROFILE`` drives the emulated board and six IMUs (a rig in
this test's process tree, on real ptys, with the walking simulator as their physics, named:
``physics="walking"``, for its known stride; the emulators' default, the virtual patient, is
tested in tests/controller/hw/test_patient_physics.py). The
dashboard's ``GET /api/status`` and the telemetry ring it streams show the gait: the
controller running on the hardware plant in torque mode through the gait states, the knee
flexing in swing as the walking simulator's knee does under the same law (Table I: 47 deg),
the thigh swinging, heel strikes and toe-offs from the foot IMU at the simulator's stride
(1.52 s at 0.75 m/s). A tare asked for while the subject walks is refused with the reason;
standing, the dashboard's tare measures the IMUs' mounting tilts and the thigh reads vertical.
"""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import httpx
import numpy as np
import pytest

from controller.hw.emulators import EmulatorRig, emulated_profile
from controller.hw.profile import save_profile
from controller.runtime.ipc import GaitEvent, RingReader, Segment
from controller.sim.walking import WalkingSim
from server.accounts import Accounts
from server.auth import hash_password
from sessions.store import open_store
from tests.support.serve import PASSWORD, free_port

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError, KeyError, httpx.HTTPError):
            v = pred()
            if v:
                return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@contextlib.contextmanager
def _serve(tmp: Path, walk: bool, mounting: dict[str, float] | None = None):
    """The rig, ``kneetune serve --hardware`` on it, a logged-in therapist and the ring."""
    (tmp / "ports").mkdir()
    rig = EmulatorRig(emulated_profile(tmp / "ports"), walk=walk, process=True, realtime=True,
                      physics="walking").start()
    for imu, deg in (mounting or {}).items():
        rig.set(imu, "mount_offset_deg", deg)
    save_profile(rig.profile, tmp / "profile.json")
    store = open_store(tmp / "data")
    Accounts(store).add_user("therapist", "therapist", hash_password(PASSWORD))
    store.close()
    port = free_port()
    log_path = tmp / "serve.log"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("KNEETUNE_PLANT_FACTORY", None)
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--hardware", str(tmp / "profile.json"),
             "--port", str(port), "--viser-port", str(free_port()), "--data-dir", str(tmp / "data")],
            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
    seg = http = None
    try:
        _wait(lambda: "dashboard at" in log_path.read_text(errors="replace") or proc.poll() is not None,
              150, "kneetune serve")
        assert proc.poll() is None, log_path.read_text(errors="replace")
        (name,) = glob.glob(f"/dev/shm/kneetune-{proc.pid}-*")
        seg = Segment.attach(os.path.basename(name))
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10)
        r = http.post("/api/auth/login", json={"username": "therapist", "password": PASSWORD})
        r.raise_for_status()
        http.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        _wait(lambda: http.get("/api/status").json()["controller"]["running"], 60, "the controller")
        ctx = {"http": http, "reader": RingReader(seg, "latest"), "rig": rig}
        _wait(lambda: ctx["reader"].counters()["ticks"] > (7000 if walk else 1500), 60, "the loop to run")
        yield ctx
        ctx.clear()  # the reader's views of the segment go before the segment is closed
    finally:
        if http is not None:
            http.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        if seg is not None:
            seg.close()
        rig.stop()


# First, before the walking instance of this module starts: two rigs and two real-time loops at
# once would leave a 2-core machine's servers too little CPU to start.
def test_the_dashboards_tare_zeroes_the_imu_offsets_on_the_standing_emulated_knee(tmp_path):
    # the prosthetic thigh IMU strapped on 6 deg off the segment axis, the sound shank's -4 deg
    with _serve(tmp_path, walk=False, mounting={"thigh_right": 6.0, "shank_left": -4.0}) as ctx:
        before = ctx["reader"].latest(300)
        r = ctx["http"].post("/api/tare")
        assert r.status_code == 200, r.text
        segs = r.json()["segments"]
        assert ctx["http"].get("/api/tare").json()["seq"] == r.json()["seq"]
        n0 = ctx["reader"].counters()["ticks"]
        _wait(lambda: ctx["reader"].counters()["ticks"] > n0 + 500, 30, "half a second after the tare")
        after = ctx["reader"].latest(300)
        audit = ctx["http"].get("/api/audit?action=tare").json()
    assert segs["thigh_right"]["angle_offset_deg"] == pytest.approx(-6.0, abs=0.3)
    assert segs["shank_left"]["angle_offset_deg"] == pytest.approx(4.0, abs=0.3)
    assert before["thigh_angle_deg"].mean() == pytest.approx(96.0, abs=0.5)
    assert after["thigh_angle_deg"].mean() == pytest.approx(90.0, abs=0.3)
    assert after["sound_shank_angle_deg"].mean() == pytest.approx(90.0, abs=0.3)
    entries = audit["entries"] if isinstance(audit, dict) else audit
    assert entries[0]["action"] == "tare" and entries[0]["applied"] is True


@pytest.fixture(scope="module")
def hardware_served(tmp_path_factory):
    with _serve(tmp_path_factory.mktemp("serve-hw"), walk=True) as ctx:
        yield ctx


def test_status_shows_the_hardware_plant_walking_in_torque_mode(hardware_served):
    st = hardware_served["http"].get("/api/status").json()
    ctl = st["controller"]
    assert ctl["running"] and ctl["plant"] == "hardware"
    assert ctl["state"] in (1, 2, 3, 4)
    assert st["safety"]["mode"] == "torque" and st["safety"]["estop"] is False
    assert st["patient"] is None          # a real knee has no body model: no falls, no patient chip


def test_the_ring_shows_the_simulators_gait(hardware_served):
    rec = hardware_served["reader"].latest(7000)
    knee, thigh = rec["knee_angle_deg"], rec["thigh_angle_deg"]
    assert np.isfinite(knee).all() and np.isfinite(thigh).all()
    hs = np.flatnonzero(rec["gait_events"] & GaitEvent.HEEL_STRIKE)
    to = np.flatnonzero(rec["gait_events"] & GaitEvent.TOE_OFF)
    assert len(hs) >= 3 and len(to) >= 3
    sim = WalkingSim()
    periods = np.diff(rec["t_ns"][hs]) * 1e-9        # host clock: a missed deadline is no record
    assert np.median(periods) == pytest.approx(sim.stride_s, abs=0.03)          # not Winter's 0.987 s
    peaks = [float(knee[a:b].max()) for a, b in pairwise(hs.tolist())]
    assert np.median(peaks) == pytest.approx(47.2, abs=3.0)                       # WalkingSim, Table I
    assert thigh.max() - thigh.min() > 25.0                                       # the thigh swings
    assert 70.0 < thigh.mean() < 110.0
    # Table I's FSM rarely leaves state 3 on this simulated gait (docs/simulator.md), so a
    # 7 s window need not hold a transition: only check the states are the FSM's
    assert set(rec["gait_state"].tolist()) <= {1, 2, 3, 4}


def test_a_tare_while_walking_is_refused_with_the_reason(hardware_served):
    r = hardware_served["http"].post("/api/tare")
    assert r.status_code == 409, r.text
    assert "mov" in r.json()["detail"] or "flexed" in r.json()["detail"]
