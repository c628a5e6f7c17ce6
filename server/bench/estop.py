"""The e-stop and the status beside concurrent report builds: does the e-stop ever wait?

``kneetune bench estop [--builds 6] [--notes 2000] [--trial-s 5] [--idle-s 10] [--json]`` starts a
private ``kneetune serve`` (simulator, temporary data directory, loopback ports), records one trial of
``--trial-s`` seconds, edits the session's notes ``--notes`` times (each edit an audit entry the report
lists), times ``POST /api/estop`` and ``GET /api/status`` every 50 ms for ``--idle-s`` seconds (the
machine's own baseline: an e-stop waits for the controller's confirmation), then starts ``--builds``
report builds at once and times both again until every build has ended. It prints the latencies'
p50, p99 and maximum of both phases and the builds' durations (from their start, queueing included).
Target: e-stop p99 <= 100 ms (builds run one at a time in their own process, `server.report_worker`).
A measurement: on a shared machine the figures are as noisy as its load.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from .stream import _log_in_when_running, private_serve

if TYPE_CHECKING:
    import httpx

#: The e-stop's answer must not wait behind a report build, ms.
TARGET_ESTOP_P99_MS = 100.0


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"n": int(a.size), "p50_ms": round(float(np.median(a)), 1), "p99_ms": round(float(np.percentile(a, 99)), 1),
            "max_ms": round(float(a.max()), 1)} if a.size else {"n": 0}


def _time_both(http: httpx.Client, estop_ms: list[float], status_ms: list[float]) -> None:
    a = time.perf_counter()
    http.post("/api/estop")
    b = time.perf_counter()
    http.get("/api/status")
    estop_ms.append((b - a) * 1e3)
    status_ms.append((time.perf_counter() - b) * 1e3)


def run(builds: int, notes: int, trial_s: float, idle_s: float = 10.0) -> dict:
    """Run the benchmark; the result as a dict (see the module docstring)."""
    import httpx

    proc, port, password = private_serve("therapist")
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
            _log_in_when_running(http, proc, password)
            http.headers["X-CSRF-Token"] = http.get("/api/auth/me").json()["csrf_token"]
            subj = http.post("/api/subjects", json={"code": "E01", "height_m": 1.78, "mass_kg": 85.0,
                                                    "prosthetic_side": "right", "amputation_level": "transfemoral"})
            sid = http.post("/api/sessions", json={"subject_id": subj.json()["id"],
                                                   "protocol_id": "pagel2017-short"}).json()["id"]
            trial = http.post(f"/api/sessions/{sid}/trials", json={"step_index": 0}).json()
            time.sleep(trial_s)
            http.post(f"/api/trials/{trial['id']}/stop", json={"accept": True, "reason": "bench"})
            for i in range(notes):
                http.put(f"/api/sessions/{sid}/notes", json={"text": f"note edit {i}", "reason": "bench"})
            started: list[str] = []

            def start() -> None:
                r = httpx.post(f"http://127.0.0.1:{port}/api/sessions/{sid}/report", json={},
                               headers=http.headers, cookies=http.cookies, timeout=60)
                started.append(r.json()["id"])

            idle_estop: list[float] = []
            idle_status: list[float] = []
            t_idle = time.monotonic() + idle_s
            while time.monotonic() < t_idle:
                _time_both(http, idle_estop, idle_status)
                time.sleep(0.05)
            threads = [threading.Thread(target=start) for _ in range(builds)]
            t0 = time.monotonic()
            for t in threads:
                t.start()
            estop_ms: list[float] = []
            status_ms: list[float] = []
            jobs: list[dict] = []
            while True:
                _time_both(http, estop_ms, status_ms)
                if all(not t.is_alive() for t in threads):
                    jobs = [http.get(f"/api/reports/{j}").json() for j in started]
                    if all(j["state"] != "running" for j in jobs):
                        break
                time.sleep(0.05)
            wall_s = time.monotonic() - t0
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    estop = _stats(estop_ms)
    return {"builds": builds, "notes": notes, "trial_s": trial_s, "wall_s": round(wall_s, 1),
            "idle": {"estop": _stats(idle_estop), "status": _stats(idle_status)},
            "estop": estop, "status": _stats(status_ms),
            "build_states": [j["state"] for j in jobs], "build_took_s": [j["took_s"] for j in jobs],
            "target_estop_p99_ms": TARGET_ESTOP_P99_MS,
            "estop_within_target": bool(estop["n"]) and estop["p99_ms"] <= TARGET_ESTOP_P99_MS}


def bench(args: argparse.Namespace) -> int:
    """Entry point of ``kneetune bench estop``."""
    result = run(args.builds, args.notes, args.trial_s, args.idle_s)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    from ..cli import main

    sys.exit(main(["bench", "estop", *sys.argv[1:]]))
