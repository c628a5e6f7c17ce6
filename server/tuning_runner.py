"""Suggested-gains jobs run in a child process, never in the server's event loop or threads.

`TuningRunner.start` spawns one process per job (``multiprocessing`` spawn context) that lowers its
priority (`NICE`), makes itself a process group (so a cancel that must terminate also ends the
evaluation pool it starts) and calls `controller.tune.run_study`, writing progress and the result
into the store's SQLite (`sessions.tuning.TuningJobs`). Cancelling sets a shared flag the study
polls between batches (``should_stop``); a child still alive `CANCEL_GRACE_S` later is terminated.
A child whose server is gone kills itself and its pool within `ORPHAN_GRACE_S` (the server that
restarts marks its job interrupted, so nothing is left to save, and a new job must not compete with it).

A job row always ends: a thread per child writes the end the child could not (it died, or the disk was
full), with the child's own error when it sent one, retrying every `FINISH_RETRY_S` until the store
takes it; `TuningRunner.reap` fails a running row that no child of this server owns.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sqlite3
import threading
import time
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from multiprocessing.synchronize import Event
from typing import Any

from controller.logs import logger
from sessions.store import Store
from sessions.tuning import TuningJob, TuningJobs

#: Niceness of a tuning child and its pool: the controller and the server come first.
NICE = 10
#: How long a cancelled study may take to reach its next batch boundary before it is terminated, s.
CANCEL_GRACE_S = 20.0
#: How long an orphaned child (its server died) lives on before it kills itself and its pool, s.
ORPHAN_GRACE_S = 0.0
#: Period of the retries that write a job's end while the store refuses it (a full disk), s.
FINISH_RETRY_S = 1.0

log = logger("server")


def default_workers() -> int:
    """Evaluation processes of a job: the cores this server may use, minus one for the controller (>= 1)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, cores - 1)


def _orphan_watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    time.sleep(ORPHAN_GRACE_S)
    os.killpg(os.getpgrp(), signal.SIGKILL)


def run_job(job_id: int, db_path: str, options: dict[str, Any], stop: Event, parent_pid: int,
            why: Connection | None = None) -> None:
    """The child: run the study of ``job_id`` with ``options`` (`controller.tune.TuneOptions` fields).

    ``why`` (the sending end of a pipe) carries the error of a failed study to the server, which writes it
    if the child cannot.
    """
    os.setpgrp()
    with contextlib.suppress(OSError):
        os.nice(NICE)
    threading.Thread(target=_orphan_watch, args=(parent_pid,), daemon=True).start()
    store = Store(db_path)
    jobs = TuningJobs(store)
    try:
        from controller.tune import run_study, tune_options

        def progress(done: int, total: int, best_cost: float | None) -> None:
            phase = "held-out" if done >= total else "searching"
            jobs.progress(job_id, phase, int(done), int(total), None if best_cost is None else float(best_cost))

        def should_stop() -> bool:
            return stop.is_set() or os.getppid() != parent_pid

        result = run_study(tune_options(**options), progress=progress, should_stop=should_stop)
        late = stop.is_set()   # a cancel after the last batch: the therapist asked for no proposal
        jobs.finish(job_id, "cancelled" if result.get("cancelled") or late else "done", result,
                    error="cancelled after its search ended: its result is kept, not offered" if late else "")
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
        if why is not None:
            with contextlib.suppress(OSError, ValueError):
                why.send(error)
        jobs.finish(job_id, "failed", error=error)
        raise
    finally:
        store.close()


class TuningRunner:
    """The tuning child processes of one server process (one at a time; the store enforces it)."""

    def __init__(self, cancel_grace_s: float = CANCEL_GRACE_S) -> None:
        self.cancel_grace_s = cancel_grace_s
        self._procs: dict[int, tuple[BaseProcess, Event, Store]] = {}
        self._owned: set[int] = set()       # jobs whose end this runner still has to see written
        self._lock = threading.Lock()
        self._claim = threading.Lock()      # a job's row and its claim are made together (see `reap`)
        self._ctx = multiprocessing.get_context("spawn")

    def add(self, jobs: TuningJobs, session_id: int, subject_id: int, mode: str, options: dict[str, Any],
            user: str) -> TuningJob:
        """`TuningJobs.add` and this runner's claim on the new job, so `reap` never takes it for a dead one."""
        with self._claim:
            job = jobs.add(session_id, subject_id, mode, options, user)
            with self._lock:
                self._owned.add(job.id)
        return job

    def reap(self, jobs: TuningJobs) -> TuningJob | None:
        """Fail the running job if no child of this runner owns it (it never started, or its end was lost).

        Returns the job then failed, else None. Raises `sqlite3.Error` if the store refuses the write.
        """
        with self._claim:
            job = jobs.running()
            with self._lock:
                owned = job is not None and job.id in self._owned
            if job is None or owned:
                return None
            jobs.finish(job.id, "failed", error="its tuning process is gone (it never started, or it ended "
                                                "without writing its end): start the job again")
        return jobs.job(job.id)

    def start(self, store: Store, job_id: int, options: dict[str, Any]) -> None:
        """Spawn the child of ``job_id``; a thread writes the job's end if the child dies without writing it."""
        stop = self._ctx.Event()
        why_recv, why_send = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=run_job, args=(job_id, store.path, options, stop, os.getpid(), why_send),
                                 name=f"kneetune-tuning-{job_id}", daemon=False)  # its pool needs children
        with self._lock:
            self._owned.add(job_id)
        try:
            proc.start()
        except BaseException:
            with self._lock:
                self._owned.discard(job_id)
            raise
        finally:
            why_send.close()
        with self._lock:
            self._procs[job_id] = (proc, stop, store)
        threading.Thread(target=self._watch, args=(store, job_id, proc, why_recv), daemon=True,
                         name=f"tuning-watch-{job_id}").start()

    def _watch(self, store: Store, job_id: int, proc: BaseProcess, why_recv: Connection) -> None:
        proc.join()
        with self._lock:
            self._procs.pop(job_id, None)
        why = ""
        with contextlib.suppress(OSError, EOFError):
            if why_recv.poll():
                why = why_recv.recv()
        why_recv.close()
        jobs = TuningJobs(store)
        complained = False
        while True:
            try:
                job = jobs.job(job_id)
                if job.state != "running":
                    break
                if job.cancel_by:
                    jobs.finish(job_id, "cancelled", error="stopped before its study ended")
                else:
                    jobs.finish(job_id, "failed", error=(f"{why} (exit code {proc.exitcode})" if why else
                                                         f"the tuning process ended without a result (exit code "
                                                         f"{proc.exitcode}): see the server's console"))
                break
            except sqlite3.OperationalError as exc:   # a full disk: written when the store takes it again
                if not complained:
                    complained = True
                    log.warning(f"tuning job {job_id} ended but its end cannot be written yet ({exc}); "
                                f"retrying every {FINISH_RETRY_S:g} s")
                time.sleep(FINISH_RETRY_S)
            except Exception:              # the store is closed (server shutdown): nothing left to write into
                break
        with self._lock:
            self._owned.discard(job_id)

    def pid(self, job_id: int) -> int | None:
        """The process id of the child of ``job_id`` while this runner watches it."""
        with self._lock:
            entry = self._procs.get(job_id)
        return None if entry is None else entry[0].pid

    def disown(self, job_id: int) -> None:
        """Give up the claim of a job whose child was never started (`reap` may then fail its row)."""
        with self._lock:
            self._owned.discard(job_id)

    def cancel(self, job_id: int) -> bool:
        """Ask the child to stop at its next batch; terminate it `cancel_grace_s` later. False if no child runs."""
        with self._lock:
            entry = self._procs.get(job_id)
        if entry is None:
            return False
        proc, stop, _ = entry
        stop.set()
        threading.Thread(target=self._terminate_late, args=(proc, self.cancel_grace_s), daemon=True,
                         name=f"tuning-cancel-{job_id}").start()
        return True

    @staticmethod
    def _terminate_late(proc: BaseProcess, grace_s: float) -> None:
        proc.join(grace_s)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if not proc.is_alive() or proc.pid is None:
                return
            try:
                os.killpg(proc.pid, sig)   # the child and its evaluation pool
            except ProcessLookupError:     # still starting: not yet its own process group
                with contextlib.suppress(ProcessLookupError):
                    os.kill(proc.pid, sig)
            proc.join(5.0)

    def stop_all(self, grace_s: float = 2.0) -> None:
        """At server shutdown: stop every child (multiprocessing would otherwise wait for them at exit)."""
        with self._lock:
            entries = list(self._procs.items())
        for job_id, (_, stop, store) in entries:
            with contextlib.suppress(Exception):
                TuningJobs(store).finish(job_id, "interrupted", error="the server stopped while the job ran: "
                                                                      "start it again")
            stop.set()
        for _, (proc, _, _) in entries:
            self._terminate_late(proc, grace_s)
