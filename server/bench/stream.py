"""``kneetune bench stream``: the telemetry stream under several clients, and what it costs.

Starts a private ``kneetune serve`` (simulator, temporary data directory, loopback ports),
logs in N websocket clients for the given time and reports per client the message rate and
the tick-to-client latency (wake-up of the newest tick in a batch to its arrival, both on
CLOCK_MONOTONIC of this machine), the server process's CPU share, and the loop's period
error p99 over every tick of the run (read from the telemetry ring) meanwhile.

Targets: >= 50 messages/s per client, latency p95 <= 50 ms, server <= 25 % of one
core, loop period error p99 <= 100 us.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import httpx

TARGETS = {"msg_per_s_min": 50.0, "latency_p95_ms_max": 50.0, "server_cpu_pct_max": 25.0,
           "loop_period_err_p99_us_max": 100.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    # user + system time of a process, s
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _server_pid(supervisor_pid: int) -> int | None:
    for task in Path(f"/proc/{supervisor_pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
            if b"server.process" in cmd:
                return int(child)
    return None


async def _client(url: str, cookie: str, seconds: float) -> dict:
    from websockets.asyncio.client import connect

    latencies, n, dropped = [], 0, 0
    async with connect(url, additional_headers={"Cookie": cookie}) as ws:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            now = time.monotonic_ns()
            n += 1
            dropped = msg.get("dropped", dropped)
            if msg.get("tick_wake_ns"):
                latencies.append((now - msg["tick_wake_ns"]) / 1e6)
        elapsed = time.monotonic() - t0
    lat = np.array(latencies) if latencies else np.array([np.nan])
    return {"messages": n, "msg_per_s": round(n / elapsed, 1), "latency_ms_p50": round(float(np.median(lat)), 2),
            "latency_ms_p95": round(float(np.percentile(lat, 95)), 2), "dropped": dropped}


def _log_in_when_running(http: httpx.Client, proc: subprocess.Popen, password: str) -> None:
    """Log ``http`` in as the bench user once the controller runs (at most 120 s)."""
    import httpx

    deadline = time.monotonic() + 120
    while True:
        if proc.poll() is not None:
            assert proc.stderr is not None
            raise RuntimeError("kneetune serve exited: " + proc.stderr.read().decode(errors="replace"))
        try:
            if http.post("/api/auth/login", json={"username": "bench", "password": password}).is_success:
                status = http.get("/api/status").json()
                if status["controller"]["running"]:
                    return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError("kneetune serve did not start within 120 s")
        time.sleep(0.3)


def private_serve(role: str) -> tuple[subprocess.Popen, int, str]:
    """A private ``kneetune serve`` (simulator, a temporary data directory, loopback ports) with one
    account ``bench`` of ``role``: the process, its HTTP port and the password."""
    from sessions.store import open_store

    from ..accounts import Accounts
    from ..auth import hash_password

    data_dir = Path(tempfile.mkdtemp(prefix="kneetune-bench-"))
    password = secrets.token_urlsafe(12)
    store = open_store(data_dir)
    Accounts(store).add_user("bench", role, hash_password(password))
    store.close()
    for _ in range(3):   # a free port another process took before the server bound it: new ports
        port = _free_port()
        proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--viser-port",
                                 str(_free_port()), "--data-dir", str(data_dir)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        if not _lost_its_port(proc, port):
            break
    return proc, port, password


def _lost_its_port(proc: subprocess.Popen, port: int, timeout_s: float = 120.0) -> bool:
    """Whether ``proc`` exited because another process took ``port`` before it bound it (then start again);
    False once the port answers, the process ends otherwise (its caller reports that) or ``timeout_s`` passes."""
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            assert proc.stderr is not None
            err = proc.stderr.read()
            proc.stderr = io.BytesIO(err)   # still readable for the caller's message
            return b"is the port in use" in err
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(f"http://127.0.0.1:{port}/api/auth/setup", timeout=1).is_success:
                return False
        time.sleep(0.3)
    return False


def run(clients: int, seconds: float) -> dict:
    """Run the benchmark; the result as a dict (see the module docstring)."""
    import httpx

    from controller.runtime.ipc import RingReader, Segment
    from controller.runtime.loop import PERIOD_NS

    proc, port, password = private_serve("viewer")
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=5) as http:
            _log_in_when_running(http, proc, password)
            cookie = "; ".join(f"{k}={v}" for k, v in http.cookies.items())
            server_pid = _server_pid(proc.pid)
            cpu0, t0 = (_cpu_s(server_pid) if server_pid else 0.0), time.monotonic()
            seg = Segment.attach(next(Path("/dev/shm").glob(f"kneetune-{proc.pid}-*")).name)
            reader = RingReader(seg, "latest")
            periods: list[np.ndarray] = []

            async def sample_ring() -> None:
                # every tick's period during the run (a reader is never felt by the controller)
                while time.monotonic() - t0 < seconds:
                    await asyncio.sleep(0.5)
                    periods.append(reader.read_new().records["period_ns"].copy())

            async def all_clients() -> list[Any]:  # the clients' results, then sample_ring's None
                url = f"ws://127.0.0.1:{port}/api/stream"
                return await asyncio.gather(*[_client(url, cookie, seconds) for _ in range(clients)],
                                            sample_ring())

            results = asyncio.run(all_clients())[:-1]
            cpu_pct = 100.0 * (_cpu_s(server_pid) - cpu0) / (time.monotonic() - t0) if server_pid else None
            lost = reader.lost_total   # the mapping goes with this process (views into it are alive)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    per = np.concatenate(periods) if periods else np.empty(0)
    err_us = np.abs(per[1:] - PERIOD_NS) / 1e3
    p99 = round(float(np.percentile(err_us, 99)), 1) if err_us.size else None
    ok = (all(r["msg_per_s"] >= TARGETS["msg_per_s_min"] for r in results)
          and all(r["latency_ms_p95"] <= TARGETS["latency_p95_ms_max"] for r in results)
          and cpu_pct is not None and cpu_pct <= TARGETS["server_cpu_pct_max"]
          and p99 is not None and p99 <= TARGETS["loop_period_err_p99_us_max"])
    return {"clients": results, "seconds": seconds, "server_cpu_pct": None if cpu_pct is None else round(cpu_pct, 1),
            "loop_ticks": int(per.size), "loop_records_lost_by_bench": lost,
            "loop_period_err_p99_us": p99,
            "loop_period_err_max_us": round(float(err_us.max()), 1) if err_us.size else None,
            "targets": TARGETS, "meets_targets": ok}


def main(args: argparse.Namespace) -> int:
    """CLI entry: ``kneetune bench stream --clients N --seconds S [--json]``."""
    result = run(args.clients, args.seconds)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for i, c in enumerate(result["clients"], 1):
            print(f"client {i}: {c['msg_per_s']:.1f} msg/s, latency p50 {c['latency_ms_p50']:.1f} ms, "
                  f"p95 {c['latency_ms_p95']:.1f} ms, dropped {c['dropped']}")
        print(f"server CPU {result['server_cpu_pct']} % of one core; loop period error p99 "
              f"{result['loop_period_err_p99_us']} us over {result['loop_ticks']} ticks")
        print("meets the targets" if result["meets_targets"] else "misses a target (see --json)")
    return 0 if result["meets_targets"] else 1
