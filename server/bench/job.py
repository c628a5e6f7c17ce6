"""A suggested-gains job beside the 1 kHz loop: what it costs the controller and the API, and how long it takes.

``kneetune bench job [--evaluations N] [--idle-s S] [--json]`` starts a private ``kneetune
serve`` (simulator, temporary data directory, loopback ports), opens a session, reads every tick's
period from the telemetry ring and times ``GET /api/status`` for ``S`` s idle, then again while a
dashboard job of ``N`` candidates (the server's default walk times and seeds) runs. It prints the
loop's period error p99 and maximum, the ticks later than 2 periods and the API latency of both
phases, the job's wall time and its prediction. A measurement, no target: on a shared machine the
figures are as noisy as its load.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .stream import _log_in_when_running, private_serve

if TYPE_CHECKING:
    import httpx

    from controller.runtime.ipc import RingReader


def _phase(http: httpx.Client, reader: RingReader, until: Callable[[], bool]) -> dict:
    """Tick periods and API latencies until ``until()`` is true."""
    from controller.runtime.loop import PERIOD_NS

    periods, latency_ms = [], []
    while not until():
        t0 = time.perf_counter()
        http.get("/api/status")
        latency_ms.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.25)
        periods.append(reader.read_new().records["period_ns"].copy())
    per = np.concatenate(periods) if periods else np.empty(0)
    err_us = np.abs(per[1:] - PERIOD_NS) / 1e3
    return {"ticks": int(per.size),
            "period_err_p99_us": round(float(np.percentile(err_us, 99)), 1) if err_us.size else None,
            "period_err_max_us": round(float(err_us.max()), 1) if err_us.size else None,
            "ticks_over_2_periods": int(np.count_nonzero(per > 2 * PERIOD_NS)),
            "status_latency_ms_p50": round(float(np.median(latency_ms)), 1),
            "status_latency_ms_max": round(float(np.max(latency_ms)), 1)}


def run(evaluations: int, idle_s: float) -> dict:
    """Run the benchmark; the result as a dict (see the module docstring)."""
    import httpx

    from controller.runtime.ipc import RingReader, Segment

    proc, port, password = private_serve("therapist")
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            _log_in_when_running(http, proc, password)
            http.headers["X-CSRF-Token"] = http.get("/api/auth/me").json()["csrf_token"]
            subj = http.post("/api/subjects", json={"code": "B01", "height_m": 1.78, "mass_kg": 85.0,
                                                    "prosthetic_side": "right", "amputation_level": "transfemoral"})
            sess = http.post("/api/sessions", json={"subject_id": subj.json()["id"], "protocol_id": "pagel2017-short"})
            reader = RingReader(Segment.attach(next(Path("/dev/shm").glob(f"kneetune-{proc.pid}-*")).name), "latest")
            reader.read_new()
            t_idle = time.monotonic() + idle_s
            idle = _phase(http, reader, lambda: time.monotonic() > t_idle)
            t0 = time.monotonic()
            job = http.post("/api/tuning/jobs", json={"session_id": sess.json()["id"], "evaluations": evaluations})
            job_id = job.json()["id"]
            state = {}

            def ended() -> bool:
                state.update(http.get(f"/api/tuning/jobs/{job_id}").json())
                return state["state"] != "running"

            during = _phase(http, reader, ended)
            wall_s = time.monotonic() - t0
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    r = state.get("result") or {}
    pred = r.get("predicted") or {}
    return {"idle": idle, "during_job": during,
            "job": {"state": state.get("state"), "evaluations": evaluations, "wall_s": round(wall_s, 1),
                    "study_elapsed_s": (r.get("study") or {}).get("elapsed_s"),
                    "options": {k: state["options"][k] for k in ("seeds", "heldout_seeds", "seconds",
                                                                 "heldout_seconds", "workers")},
                    "stance_rmse_deg": {k: (pred.get(k) or {}).get("stance_rmse_deg") for k in ("start", "proposal")},
                    "improved": r.get("improved")}}


def bench(args: argparse.Namespace) -> int:
    """Entry point of ``kneetune bench job``."""
    result = run(args.evaluations, args.idle_s)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for name in ("idle", "during_job"):
            ph = result[name]
            print(f"{name}: period error p99 {ph['period_err_p99_us']} us, max {ph['period_err_max_us']} us, "
                  f"{ph['ticks_over_2_periods']} of {ph['ticks']} ticks over 2 ms; /api/status p50 "
                  f"{ph['status_latency_ms_p50']} ms, max {ph['status_latency_ms_max']} ms")
        print(f"job: {json.dumps(result['job'])}")
    return 0


if __name__ == "__main__":
    from ..cli import main

    sys.exit(main(["bench", "job", *sys.argv[1:]]))
