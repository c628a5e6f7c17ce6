"""A suggested-gains job across the server's life, through a real `kneetune serve`: the server process killed
mid-search is restarted by the supervisor and marks the job interrupted, the orphaned search stops by
itself, a new job may start; a Ctrl-C of ``kneetune serve`` stops a running search and leaves no process."""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import time

import httpx
import pytest

from sessions.store import open_store
from sessions.tuning import TuningJobs
from tests.support.procs import children, proc_stat
from tests.support.serve import Served, login

pytestmark = pytest.mark.slow

TINY = {"evaluations": 5000, "seeds": 1, "heldout_seeds": 1, "seconds": 3.0, "heldout_seconds": 3.0}


def _server_pid(served: Served) -> int:
    return next(p for p, cmd in children(served.proc.pid).items() if "-m server.process" in cmd)


def _until(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError, StopIteration):
            got = pred()
            if got:
                return got
        time.sleep(0.2)
    raise TimeoutError(what)


def _searching_job(c: httpx.Client, sid: int, served: Served) -> tuple[int, int]:
    """Start a long job; (its id, its child's pid) once it has scored candidates."""
    r = c.post("/api/tuning/jobs", json={"session_id": sid, **TINY})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    _until(lambda: c.get(f"/api/tuning/jobs/{job_id}").json()["done"] > 0, 60, "the search did not start")
    child = next(p for p, cmd in children(_server_pid(served)).items() if "spawn_main" in cmd)
    return job_id, child


def _group(pgid: int) -> list[int]:
    return [int(d[6:]) for d in glob.glob("/proc/[0-9]*")
            if (st := proc_stat(int(d[6:]))) is not None and int(st[2]) == pgid and st[0] != "Z"]


def test_a_search_outlives_no_server(tmp_path, monkeypatch):
    monkeypatch.setenv("KNEETUNE_TUNING_WORKERS", "2")   # a real evaluation pool under each search
    served = Served(tmp_path)
    try:
        served.wait_ready()
        with httpx.Client(base_url=served.url, timeout=10) as c:
            login(c, "therapist")
            subj = c.post("/api/subjects", json={"code": "L01", "height_m": 1.8, "mass_kg": 80.0,
                                                 "prosthetic_side": "left", "amputation_level": "transfemoral"})
            sid = c.post("/api/sessions", json={"subject_id": subj.json()["id"],
                                                "protocol_id": "pagel2017-short"}).json()["id"]
            job_id, child = _searching_job(c, sid, served)
            os.kill(_server_pid(served), signal.SIGKILL)             # the server dies mid-search
            _until(lambda: c.get(f"/api/tuning/jobs/{job_id}").json()["state"] == "interrupted", 60,
                   "the restarted server did not mark the job")
            _until(lambda: not _group(child), 60, "the orphaned search (or its pool) did not stop")
            job2, child2 = _searching_job(c, sid, served)             # one at a time is not blocked
            assert len(_group(child2)) >= 3                            # the search and its two workers
        served.stop()                                                  # Ctrl-C of kneetune serve
        _until(lambda: not _group(child2), 15, "the search or its pool outlived kneetune serve")
        store = open_store(tmp_path)
        assert TuningJobs(store).job(job2).state == "interrupted"
        store.close()
    finally:
        served.stop()
