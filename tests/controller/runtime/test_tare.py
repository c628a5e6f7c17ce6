"""Static tare from the dashboard: the mailbox command, the route, the hardware.

- `Loop` refuses a tare, with the reason, for the simulator, a moving or flexed leg, a running
  trial, a bad duration or a tare already running; it accepts a still, upright leg, and
  publishes the outcome (done with the offsets, or refused when the leg moved).
- ``POST /api/tare`` (therapist) waits for that outcome and audits it; the auth matrix is in
  ``tests/server/test_api_access.py``.
- On the emulated ANGELAA (standing, real ptys, the real loop and mailbox): IMUs mounted tilted
  and with a gyro bias read the thigh off vertical until the tare, which measures both.
"""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient

from controller import law
from controller.errors import PlantError
from controller.hw.testing import emulated_plant
from controller.law.frames import SensorFrame
from controller.law.params import ControllerConfig
from controller.runtime.ipc import MailboxClient, RingReader, Segment
from controller.runtime.loop import Loop
from controller.sim.walking import WalkingSim
from sessions.store import Store
from tests.support.fakes import FakeController, add_users, login, make_app

from ...support.realtime import host_realtime


class TarePlant:
    """A plant with IMUs to tare; `finish_tare` says what the emulated hardware would."""

    kind = "hardware"

    def __init__(self, moved: bool = False):
        self.moved = moved
        self.begun = 0

    def begin_tare(self) -> None:
        self.begun += 1

    def finish_tare(self) -> dict:
        if self.moved:
            raise PlantError("the leg moved during the tare (thigh_right turned at 35 deg/s, limit 20)")
        return {"thigh_right": {"angle_offset_deg": -6.0, "gyro_bias_rad_s": 0.02, "samples": 1000}}


def _loop(plant, **frame) -> Loop:
    lp = Loop(plant, ControllerConfig())
    lp.state = law.TickState(lp.tcfg)
    lp._frame = f = SensorFrame()
    for k, v in frame.items():
        setattr(f, k, v)
    return lp


def test_simulator_refuses_with_a_reason():
    ok, reason, _ = _loop(WalkingSim()).handle({"op": "tare"})
    assert not ok and "not needed for the simulator" in reason


@pytest.mark.parametrize(("frame", "cmd", "needle"), [
    ({"knee_velocity_deg_s": 40.0}, {}, "moving"),
    ({"thigh_velocity_deg_s": -30.0}, {}, "moving"),
    ({"knee_angle_deg": 35.0}, {}, "flexed"),
    ({"thigh_velocity_deg_s": float("nan")}, {}, "not measured"),
    ({}, {"duration_s": 60}, "duration_s"),
    ({}, {"duration_s": "1"}, "duration_s"),
])
def test_refused_unless_still_and_upright(frame, cmd, needle):
    plant = TarePlant()
    lp = _loop(plant, **frame)
    ok, reason, _ = lp.handle({"op": "tare", **cmd})
    assert not ok and needle in reason, reason
    assert plant.begun == 0 and lp._tare_end_ns == 0


def test_refused_during_a_trial_and_while_running():
    plant = TarePlant()
    lp = _loop(plant)
    assert lp.handle({"op": "trial_start", "trial_id": 3})[0]
    ok, reason, _ = lp.handle({"op": "tare"})
    assert not ok and "trial 3 is running" in reason
    assert lp.handle({"op": "trial_stop"})[0]
    ok, reason, detail = lp.handle({"op": "tare"})
    assert ok, reason
    assert detail["tare"]["state"] == "running" and plant.begun == 1
    ok, reason, _ = lp.handle({"op": "tare"})
    assert not ok and "already running" in reason


def test_outcome_is_published_done_or_refused():
    lp = _loop(TarePlant())
    assert lp.handle({"op": "tare", "duration_s": 0.5})[0]
    lp._finish_tare()
    st = lp._tare_status
    assert st["state"] == "done" and st["seq"] == 1
    assert st["segments"]["thigh_right"]["angle_offset_deg"] == -6.0
    lp.plant.moved = True
    assert lp.handle({"op": "tare"})[0]
    lp._finish_tare()
    st = lp._tare_status
    assert st["state"] == "refused" and st["seq"] == 2 and "moved" in st["reason"]


class TicklessController(FakeController):
    """`FakeController` that publishes the tare and finishes it at once (as the next ticks would)."""

    def config(self) -> dict | None:
        return {**super().config(), "tare": self.loop._tare_status}

    def send(self, command: dict, timeout_s: float = 1.0):
        reply = super().send(command, timeout_s)
        if reply.accepted and command["op"] == "tare":
            self.loop._finish_tare()
        return reply


def _therapist(plant) -> tuple[TestClient, Store, TicklessController]:
    store = Store(":memory:")
    add_users(store)
    ctl = TicklessController()
    ctl.loop.plant = plant
    ctl.loop._frame = SensorFrame()
    c = TestClient(make_app(store, ctl))
    login(c, "therapist")
    return c, store, ctl


def test_route_returns_the_offsets_and_audits():
    c, store, _ = _therapist(TarePlant())
    r = c.post("/api/tare")
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "done" and r.json()["segments"]["thigh_right"]["samples"] == 1000
    assert c.get("/api/tare").json()["state"] == "done"
    (entry,) = store.audit_entries(action="tare")
    assert entry.applied and entry.new["thigh_right"]["angle_offset_deg"] == -6.0


def test_route_409_with_the_reason_and_audits_not_applied():
    c, store, ctl = _therapist(TarePlant(moved=True))
    r = c.post("/api/tare")
    assert r.status_code == 409 and "moved" in r.json()["detail"]
    ctl.loop._frame.knee_velocity_deg_s = 50.0
    r = c.post("/api/tare")
    assert r.status_code == 409 and "moving" in r.json()["detail"]
    entries = store.audit_entries(action="tare")
    assert len(entries) == 2 and not any(e.applied for e in entries)


def test_route_refuses_for_the_simulator():
    c, _, ctl = _therapist(None)
    ctl.loop.plant = WalkingSim()
    r = c.post("/api/tare")
    assert r.status_code == 409 and "simulator" in r.json()["detail"]


# --- the emulated hardware, through the real loop and mailbox -------------------------------------

def test_tare_zeroes_the_imu_offsets_on_the_emulated_hardware():
    plant, rig = emulated_plant(walk=False, start=False, realtime=True)
    seg = Segment.create(1024)
    try:
        rig.set("thigh_right", "mount_offset_deg", 6.0)       # strapped on 6 deg off the segment axis
        rig.set("thigh_right", "gyro_bias_rad_s", 0.02)       # and a gyro bias of 1.1 deg/s
        rig.set("shank_left", "mount_offset_deg", -4.0)
        lp = Loop(plant, ControllerConfig(), seg)
        th = threading.Thread(target=lp.run, kwargs={"max_ticks": 60_000}, daemon=True)
        with host_realtime():
            th.start()
            reader = RingReader(seg, "latest")
            deadline = time.monotonic() + 20
            while reader.write_count() < 1500 and time.monotonic() < deadline:
                time.sleep(0.05)
            before = reader.latest(200)
            mb = MailboxClient(seg)
            try:
                reply = mb.send({"op": "tare"}, 5.0)
                assert reply.accepted, reply.reason
                seq = reply.detail["tare"]["seq"]
                deadline = time.monotonic() + 10
                while time.monotonic() < deadline:
                    tare = (reader.config() or {}).get("tare", {})
                    if tare.get("seq") == seq and tare.get("state") != "running":
                        break
                    time.sleep(0.05)
            finally:
                mb.close()
            assert tare["state"] == "done", tare
            time.sleep(0.5)
            after = reader.latest(200)
            lp.stop()
            th.join(10)
    finally:
        plant.stop()
        rig.stop()
        seg.close()
        seg.unlink()
    segs = tare["segments"]
    assert segs["thigh_right"]["angle_offset_deg"] == pytest.approx(-6.0, abs=0.3)
    assert segs["thigh_right"]["gyro_bias_deg_s"] == pytest.approx(1.146, abs=0.1)
    assert segs["shank_left"]["angle_offset_deg"] == pytest.approx(4.0, abs=0.3)
    assert abs(segs["thigh_left"]["angle_offset_deg"]) < 0.3           # mounted straight: unchanged
    # the controller saw the thigh tilted before (the mounting, plus part of the bias times the
    # filter's time constant, still settling), and sees it vertical (90 deg) after
    tau_s = plant.profile.complementary_tau_s
    assert 95.7 < before["thigh_angle_deg"].mean() < 96.3 + 1.146 * tau_s
    assert after["thigh_angle_deg"].mean() == pytest.approx(90.0, abs=0.3)
    assert after["sound_shank_angle_deg"].mean() == pytest.approx(90.0, abs=0.3)
