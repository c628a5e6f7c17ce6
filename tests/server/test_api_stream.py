"""``WS /api/stream`` over a real shared-memory ring: rate, decimation, auth, slow clients."""

from __future__ import annotations

import json
import threading
import time

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from controller.law.frames import Command, SensorFrame
from controller.runtime.ipc import RingWriter, Segment
from server import stream
from server.settings import Settings
from server.telemetry import Telemetry
from sessions.store import Store
from tests.support.fakes import add_users, login, make_app


class Writer(threading.Thread):
    """Publishes synthetic ticks at ~1 kHz until stopped."""

    def __init__(self, seg: Segment):
        super().__init__(daemon=True)
        self.w = RingWriter(seg)
        self.stop = threading.Event()

    def run(self) -> None:
        f, c = SensorFrame(), Command()
        tick = 0
        t0 = time.monotonic()
        while not self.stop.is_set():
            while tick < (time.monotonic() - t0) * 1000:
                f.t_ns = time.monotonic_ns()
                f.knee_angle_deg = 30.0 + tick % 50
                f.thigh_angle_deg = 100.0
                c.gait_state = 1 + (tick // 250) % 4
                c.knee_torque_nm = float("nan") if tick == 3 else 5.0
                c.reference_knee_angle_deg = 31.0
                self.w.publish(tick, f, c, 2, 7, 0, 0, 1_000_000, 10_000, 0)
                tick += 1
            time.sleep(0.001)


@pytest.fixture
def ring():
    seg = Segment.create(n_slots=1 << 12)
    w = Writer(seg)
    w.start()
    yield seg
    w.stop.set()
    w.join()
    seg.close()
    seg.unlink()


def _client(seg, role="viewer"):
    s = Store(":memory:")
    add_users(s)
    app = make_app(s, None)
    app.dependency_overrides.clear()
    app.state.telemetry = Telemetry(Settings(shm_name=seg.name))
    c = TestClient(app)
    if role:
        login(c, role)
    return c


def test_stream_delivers_decimated_batches_at_50_per_second(ring):
    c = _client(ring)
    with c.websocket_connect("/api/stream") as ws:
        ws.receive_text()  # the first batch may be short
        t0 = time.monotonic()
        msgs = [json.loads(ws.receive_text()) for _ in range(25)]
        rate = 25 / (time.monotonic() - t0)
    assert rate > 35  # 50/s nominal; slack for a loaded 2-core machine
    m = msgs[-1]
    assert m["type"] == "telemetry" and m["flags"] == 2 and m["schedule_version"] == 7
    assert m["pose"]["thigh_deg"] == 100.0
    samples = sum(len(x["t_s"]) for x in msgs)
    span = msgs[-1]["t_s"][-1] - msgs[0]["t_s"][0]
    assert 200 < samples / span < 300  # 250 Hz
    assert all(len(x["knee_deg"]) == len(x["t_s"]) == len(x["gait_state"]) for x in msgs)
    stream.TelemetryBatch.model_validate(m)  # the message is its own model


def test_message_model_round_trips():
    import numpy as np

    from controller.runtime.ipc import RECORD_DTYPE
    rec = np.zeros(8, RECORD_DTYPE)
    rec["tick"] = np.arange(8)
    rec["knee_torque_nm"] = [1, 2, 3, 4, np.nan, 6, 7, 8]
    rec["thigh_angle_deg"] = np.nan
    rec["t_ns"] = np.arange(8) * 1_000_000
    rec["gait_events"][5] = 1  # heel strike on a tick the decimation drops
    b = stream.build_batch(rec, rec[-1], seq=1, lost=0)
    assert b.torque_nm == [1.0, None] and b.pose.thigh_deg is None
    assert b.heel_strike_t_s == [0.005]
    assert stream.TelemetryBatch.model_validate_json(b.model_dump_json()) == b


def test_stream_needs_a_session_and_own_origin(ring):
    c = _client(ring, role=None)
    with c.websocket_connect("/api/stream") as ws, pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_text()
    assert exc.value.code == stream.CLOSE_UNAUTHENTICATED
    c = _client(ring)
    with c.websocket_connect("/api/stream", headers={"Origin": "http://evil.example"}) as ws, \
            pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_text()
    assert exc.value.code == stream.CLOSE_FORBIDDEN


def test_a_slow_client_drops_its_own_batches():
    hub_client = stream._Client()
    for i in range(10):
        hub_client.offer(str(i))
    assert hub_client.dropped == 10 - stream.CLIENT_QUEUE
    assert hub_client.queue.get_nowait() == str(10 - stream.CLIENT_QUEUE)


def test_hub_feeds_a_fast_client_while_a_stalled_one_only_loses_its_own_batches():
    import asyncio

    import numpy as np

    from controller.runtime.ipc import RECORD_DTYPE, Batch, TickClock

    class Reader:
        tick = 0

        def read_new(self, max_records=None):
            rec = np.zeros(20, RECORD_DTYPE)
            rec["tick"] = np.arange(self.tick, self.tick + 20)
            self.tick += 20
            return Batch(rec, 0)

        def tick_clock(self):
            return TickClock(0, 0)

    class Tele:
        def reader(self, start="latest"):
            return Reader()

    async def scenario():
        hub = stream.StreamHub(Tele())
        fast, stalled = hub.subscribe(), hub.subscribe()
        got = []

        async def consume():
            while True:
                got.append(await fast.queue.get())

        task = asyncio.create_task(consume())
        await asyncio.sleep(0.6)
        task.cancel()
        hub.unsubscribe(fast)
        hub.unsubscribe(stalled)
        return got, stalled

    got, stalled = asyncio.run(scenario())
    assert len(got) >= 20  # ~33 at 55/s: unaffected by the stalled client
    assert stalled.queue.qsize() == stream.CLIENT_QUEUE and stalled.dropped >= len(got) - stream.CLIENT_QUEUE - 2


def test_whatever_the_client_sends_the_stream_goes_on(ring):
    c = _client(ring)
    with c.websocket_connect("/api/stream") as ws:
        ws.send_bytes(b"\x00\xff")
        ws.send_text("hello")
        msgs = [json.loads(ws.receive_text()) for _ in range(10)]
    assert all(m["type"] == "telemetry" for m in msgs)
