"""``WS /api/stream``: live telemetry for the dashboard, decimated to what a screen shows.

One hub task per server reads the controller's ring every `BATCH_S` (55 messages/s), keeps
every `DECIMATE`-th tick (1 kHz -> 250 Hz) and turns them into one `TelemetryBatch` JSON text,
built once and handed to every client. Each client has its own small queue: a client that
cannot keep up loses its own oldest batches (counted in ``dropped``) and never slows the hub,
the controller or the other clients. The hub runs while at least one client is connected.

The socket checks the session cookie and the Origin like every ``/api`` route; it closes with
4401 (not logged in) or 4403 (foreign origin). The session is checked again every
`SESSION_RECHECK_S` while the socket is open: a logout, an expiry or a removed account ends
the stream with 4401.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import TYPE_CHECKING, SupportsFloat

import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import BaseModel, Field

from controller.runtime.ipc import IpcError, RingReader
from controller.runtime.loop import PERIOD_NS

from . import auth
from .accounts import Accounts

if TYPE_CHECKING:
    from .telemetry import Telemetry

router = APIRouter(tags=["stream"])

#: Period of the batches, s (55 messages/s: at least 50 despite timer slack).
BATCH_S = 1 / 55
#: Keep every n-th tick: 1 kHz / 4 = 250 Hz for the plots.
DECIMATE = 4
#: Batches a client may have waiting before its oldest are dropped.
CLIENT_QUEUE = 4
CLOSE_UNAUTHENTICATED = 4401
CLOSE_FORBIDDEN = 4403
#: How often an open stream checks that its session still exists, s.
SESSION_RECHECK_S = 2.0


class Pose(BaseModel):
    """Latest-only leg pose for the 3D view (absolute segment angles, Winter convention, deg)."""

    thigh_deg: float | None
    knee_deg: float | None
    sound_thigh_deg: float | None
    sound_shank_deg: float | None


class TelemetryBatch(BaseModel):
    """One stream message: columns of decimated samples (oldest first) plus the latest state.

    Angles in deg, torques in Nm, times in s of the controller's monotonic clock; a value the
    controller reported as not-a-number is null.
    """

    type: str = Field(default="telemetry", description='always "telemetry"')
    seq: int = Field(description="message counter of this hub")
    t_s: list[float]
    knee_deg: list[float | None]
    reference_deg: list[float | None]
    torque_nm: list[float | None] = Field(description="commanded knee torque after the safety layer")
    tau_impedance_nm: list[float | None]
    tau_adaptive_nm: list[float | None]
    gait_state: list[int]
    heel_strike_t_s: list[float] = Field(description="times of the prosthetic side's heel strikes in this batch")
    safety_events: int = Field(description="controller.law.safety.Event flags raised in this batch (OR)")
    flags: int = Field(description="controller.runtime.ipc.Flag bits of the newest tick")
    schedule_version: int
    pose: Pose | None
    lost: int = Field(description="ring records lost by the hub (reader overrun)")
    dropped: int = Field(default=0, description="batches this client lost for being slow")
    tick_wake_ns: int = Field(description="CLOCK_MONOTONIC time the newest tick woke, ns (0 if unknown)")
    sent_ns: int = Field(description="CLOCK_MONOTONIC time the batch was built, ns")


def _col(x: np.ndarray, digits: int) -> list[float | None]:
    return [None if not math.isfinite(v) else v for v in np.round(x.astype(float), digits).tolist()]


def _num(v: SupportsFloat) -> float | None:
    v = float(v)
    return round(v, 2) if math.isfinite(v) else None


def build_batch(records: np.ndarray, newest: np.ndarray | None, seq: int, lost: int,
                clock: tuple[int, int] = (0, PERIOD_NS)) -> TelemetryBatch | None:
    """The message for a run of ring records (``controller.runtime.ipc.RECORD_DTYPE``); None if there is nothing.

    Parameters
    ----------
    records : numpy.ndarray
        New records, oldest first; those whose ``tick`` is a multiple of `DECIMATE` are kept.
    newest : numpy.ndarray or None
        The newest record (pose, flags), even if decimated away.
    clock : (int, int)
        Deadline of tick 0 and the tick period from the segment header, ns, to date the newest
        tick; (0, ...) if unknown.
    """
    if newest is None:
        return None
    keep = records[records["tick"] % DECIMATE == 0] if records.size else records
    return TelemetryBatch(
        seq=seq,
        t_s=np.round(keep["t_ns"] / 1e9, 4).tolist(),
        knee_deg=_col(keep["knee_angle_deg"], 2),
        reference_deg=_col(keep["reference_knee_angle_deg"], 2),
        torque_nm=_col(keep["knee_torque_nm"], 2),
        tau_impedance_nm=_col(keep["tau_impedance_nm"], 2),
        tau_adaptive_nm=_col(keep["tau_adaptive_nm"], 2),
        gait_state=keep["gait_state"].astype(int).tolist(),
        heel_strike_t_s=np.round(records["t_ns"][(records["gait_events"] & 1) == 1] / 1e9, 4).tolist()
        if records.size else [],
        safety_events=int(np.bitwise_or.reduce(records["safety_events"])) if records.size else 0,
        flags=int(newest["flags"]),
        schedule_version=int(newest["schedule_version"]),
        pose=Pose(thigh_deg=_num(newest["thigh_angle_deg"]), knee_deg=_num(newest["knee_angle_deg"]),
                  sound_thigh_deg=_num(newest["sound_thigh_angle_deg"]),
                  sound_shank_deg=_num(newest["sound_shank_angle_deg"])),
        lost=lost,
        tick_wake_ns=clock[0] + int(newest["tick"]) * clock[1] + int(newest["lateness_ns"]) if clock[0] else 0,
        sent_ns=time.monotonic_ns(),
    )


class _Client:
    __slots__ = ("queue", "dropped")

    def __init__(self) -> None:
        self.queue: asyncio.Queue[str] = asyncio.Queue(CLIENT_QUEUE)
        self.dropped = 0

    def offer(self, text: str) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(text)


class StreamHub:
    """Reads the ring on a timer and fans each batch out to the connected clients."""

    def __init__(self, telemetry: Telemetry) -> None:
        self._telemetry = telemetry
        self._clients: set[_Client] = set()
        self._task: asyncio.Task | None = None
        self.seq = 0

    def subscribe(self) -> _Client:
        """A new client queue; starts the hub task if it is not running."""
        client = _Client()
        self._clients.add(client)
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._run())
        return client

    def unsubscribe(self, client: _Client) -> None:
        """Forget a client; the hub stops when the last one leaves."""
        self._clients.discard(client)
        if not self._clients and self._task is not None:
            self._task.cancel()
            self._task = None

    async def _run(self) -> None:
        reader = None
        next_t = time.monotonic()
        while self._clients:
            next_t += BATCH_S
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if next_t < time.monotonic() - 1.0:
                next_t = time.monotonic()   # fell far behind (suspended): do not burst
            if reader is None:
                try:
                    reader = self._telemetry.reader("latest")
                except (IpcError, AttributeError):
                    await asyncio.sleep(0.5)
                    continue
            try:
                batch = reader.read_new(max_records=2000)
                if not batch.records.size:
                    continue
                self.seq += 1
                msg = build_batch(batch.records, batch.records[-1], self.seq, batch.lost, _clock(reader))
                assert msg is not None
                text = msg.model_dump_json(exclude={"dropped"})
            except Exception:  # the segment went away (shutdown, a new controller): attach again
                reader = None
                continue
            for client in list(self._clients):
                client.offer(text)


def _clock(reader: RingReader) -> tuple[int, int]:
    """Deadline of tick 0 and the period, ns, from the segment header."""
    t0, period = reader.tick_clock()
    return t0, period or PERIOD_NS


def _hub(ws: WebSocket) -> StreamHub:
    hub = getattr(ws.app.state, "stream_hub", None)  # made by the first stream
    if hub is None:
        hub = ws.app.state.stream_hub = StreamHub(ws.app.state.telemetry)
    return hub


async def _admitted(ws: WebSocket, accounts: Accounts, token: str | None) -> bool:
    """Whether the socket comes from our origin with a valid login; closed with the reason if not."""
    if not auth.origin_ok(ws.headers.get("origin"), ws.headers.get("host"), ws.url.scheme):
        await ws.close(CLOSE_FORBIDDEN, "foreign origin")
        return False
    if await asyncio.to_thread(auth.session_of, accounts, token) is None:
        await ws.close(CLOSE_UNAUTHENTICATED, "log in first")
        return False
    return True


@router.websocket("/api/stream")
async def stream(ws: WebSocket) -> None:
    """Telemetry batches (`TelemetryBatch`), 55 a second, while the socket is open."""
    await ws.accept()
    accounts = Accounts(ws.app.state.store)
    token = ws.cookies.get(auth.COOKIE_NAME)
    if not await _admitted(ws, accounts, token):
        return
    hub = _hub(ws)
    client = hub.subscribe()

    async def drain_incoming() -> None:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while (await ws.receive())["type"] != "websocket.disconnect":
                pass   # the client sends nothing we need; this notices the close

    closed = asyncio.get_running_loop().create_task(drain_incoming())
    recheck_at = time.monotonic() + SESSION_RECHECK_S
    try:
        while not closed.done():
            if time.monotonic() >= recheck_at:
                recheck_at = time.monotonic() + SESSION_RECHECK_S
                if await asyncio.to_thread(auth.session_of, accounts, token) is None:
                    await ws.close(CLOSE_UNAUTHENTICATED, "the session ended: log in again")
                    break
            getter = asyncio.ensure_future(client.queue.get())
            done, _ = await asyncio.wait({getter, closed}, return_when=asyncio.FIRST_COMPLETED)
            if getter not in done:
                getter.cancel()
                break
            text = getter.result()
            if client.dropped:
                text = text[:-1] + f',"dropped":{client.dropped}}}'
            await ws.send_text(text)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.unsubscribe(client)
        closed.cancel()
