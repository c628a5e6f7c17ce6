"""Report and archive builds in one child process, one build at a time, never in the API process.

A build (`sessions.report.build_report` rendered by `sessions.report_html` and `sessions.report_pdf`, or
`sessions.export.deidentified_archive`) takes seconds of CPU; in the server's threads it would hold the
interpreter lock that the e-stop and status routes need (six at once make an e-stop wait 5.6 s). The API
process only queues a build and collects its progress and result over a pipe: a thread feeds the builds,
oldest first, to one spawned child at the lowest priority (SCHED_IDLE, else `NICE`) that reads the store
file itself (SQLite WAL: its reads never block a writer). SCHED_IDLE gets only CPU nobody else wants, so
on a machine whose every core is busy a build would never end: a build that got less than
`STARVED_SHARE` of a core over `STARVED_S` is started again in a child at `NICE` (no privilege needed to
start lower), which builds what is queued behind it too; once the queue is empty the next build is back
at SCHED_IDLE. A child that dies fails the build it had (build it again) and is replaced at the next
build; an idle child exits after `IDLE_EXIT_S`. """

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sessions.analysis import AnalysisOptions

if TYPE_CHECKING:
    from sessions.report import Progress

#: Niceness of the build child: the controller and the API come first.
NICE = 10
#: An idle child exits after this long, s (its memory back to the machine).
IDLE_EXIT_S = 60.0
#: How often the feeding thread checks that a building child is still alive, s.
POLL_S = 0.5
#: A SCHED_IDLE build with less than this share of one core over `STARVED_S` is starved.
STARVED_SHARE = 0.1
STARVED_S = 3.0
_CLK_TCK = os.sysconf("SC_CLK_TCK")

#: ``(kind, store path, session id, data dir, AnalysisOptions fields or None, lang)``.
Request = tuple[str, str, int, str, dict[str, Any] | None, str]
#: Called with ``("progress", fraction, what)``, then once ``("done", parts)`` or ``("failed", message)``.
Report = Callable[..., None]


def _build(req: Request, progress: Callable[[float, float], Progress]) -> dict[str, str | bytes]:
    from sessions.clinic import Clinic
    from sessions.export import deidentified_archive
    from sessions.report import build_report
    from sessions.report_html import render_html
    from sessions.report_pdf import render_pdf
    from sessions.store import Store

    kind, path, session_id, data_dir, options, lang = req
    opts = None if options is None else AnalysisOptions(**options)
    store = Store(path)
    try:
        clinic = Clinic(store)
        if kind == "archive":
            return {"zip": deidentified_archive(clinic, session_id, data_dir, opts, progress=progress(0.0, 1.0))}
        rep = build_report(clinic, session_id, data_dir, opts, progress(0.0, 0.6))
        html = render_html(rep, progress(0.6, 0.8), lang=lang)
        return {"html": html, "pdf": render_pdf(rep, progress(0.8, 1.0), lang=lang)}
    finally:
        store.close()


def cpu_s(pid: int | None) -> float | None:
    """CPU time (user + system) process ``pid`` has used, s; None if it cannot be read (or ``pid`` is None)."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK   # utime, stime: fields 14 and 15 of proc(5)
    except (OSError, ValueError, IndexError):
        return None


def serve(conn: Connection, idle: bool = True) -> None:
    """The child: build each request received on ``conn`` and answer on it; ends at ``None`` or EOF.

    ``idle``: at SCHED_IDLE (an e-stop's answer must not wait behind a build's time slice), else
    only at niceness `NICE`.
    """
    with contextlib.suppress(OSError):
        os.nice(NICE)
    if idle:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return

        def progress(lo: float, hi: float) -> Progress:
            def cb(f: float, what: str) -> None:
                conn.send(("progress", lo + (hi - lo) * float(f), str(what)))
            return cb

        try:
            conn.send(("done", _build(req, progress)))
        except Exception as exc:
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))


class ReportWorker:
    """The build child of one server process and the thread that feeds it, oldest build first."""

    def __init__(self, idle_exit_s: float = IDLE_EXIT_S) -> None:
        self.idle_exit_s = idle_exit_s
        self._queue: queue.Queue[tuple[Request, Report] | None] = queue.Queue()
        self._ctx = multiprocessing.get_context("spawn")
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._idle = True
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.lifted = 0

    def submit(self, req: Request, report: Report) -> int:
        """Queue a build; returns how many builds are ahead of it."""
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._feed, daemon=True, name="report-worker")
                self._thread.start()
            ahead = self._queue.qsize()
            self._queue.put((req, report))
        return ahead

    def pid(self) -> int | None:
        """The build child's process id while it lives."""
        proc = self._proc
        return proc.pid if proc is not None and proc.is_alive() else None

    def _spawn(self, idle: bool = True) -> tuple[BaseProcess, Connection]:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=serve, args=(child, idle), name="kneetune-reports", daemon=True)
        proc.start()
        assert proc.pid is not None
        if idle:   # idle from its first instruction, not only once `serve` runs (start-up is CPU too)
            with contextlib.suppress(OSError, AttributeError):
                os.setpriority(os.PRIO_PROCESS, proc.pid, NICE)
                os.sched_setscheduler(proc.pid, os.SCHED_IDLE, os.sched_param(0))
        child.close()
        self._proc, self._conn, self._idle = proc, parent, idle
        return proc, parent

    def _retire(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
            conn.close()
        if proc is not None:
            proc.join(2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(2.0)

    def _feed(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=self.idle_exit_s)
            except queue.Empty:
                self._retire()
                continue
            if item is None:
                self._retire()
                return
            req, report = item
            try:
                self._run(req, report)
            except Exception as exc:   # the pipe broke (the child died): this build fails, the next respawns
                self._retire()
                report("failed", f"the report process ended while building ({type(exc).__name__}): build it again")
            if not self._idle and self._queue.empty():   # the queue drained: the next build starts idle again
                self._retire()

    def _run(self, req: Request, report: Report) -> None:
        proc, conn = self._proc, self._conn
        if proc is None or conn is None or not proc.is_alive():
            self._retire()
            proc, conn = self._spawn()
        conn.send(req)
        t0, cpu0 = time.monotonic(), cpu_s(proc.pid)
        shown = 0.0   # progress never goes back, not even for a build started again
        while True:
            if not conn.poll(POLL_S):
                if not proc.is_alive():
                    code = proc.exitcode
                    self._retire()
                    report("failed", f"the report process ended while building (exit code {code}): build it again")
                    return
                now = time.monotonic()
                if self._idle and now - t0 >= STARVED_S:
                    cpu = cpu_s(proc.pid)
                    if cpu is not None and cpu0 is not None and cpu - cpu0 < STARVED_SHARE * (now - t0):
                        self._retire()   # every core is busy: SCHED_IDLE would never finish it
                        proc, conn = self._spawn(idle=False)
                        self.lifted += 1
                        report("progress", shown, "every core is busy: building again at a higher priority")
                        conn.send(req)
                        cpu = cpu_s(proc.pid)
                    t0, cpu0 = now, cpu
                continue
            msg = conn.recv()
            if msg[0] == "progress":
                shown = max(shown, msg[1])
                report("progress", shown, msg[2])
                continue
            report(*msg)
            return

    def stop(self, grace_s: float = 2.0) -> None:
        """At server shutdown: end the feeding thread and the child (queued builds are dropped)."""
        self._queue.put(None)
        thread = self._thread
        if thread is not None:
            thread.join(grace_s)
        if thread is None or thread.is_alive():
            self._retire()


def request(kind: str, store_path: str, session_id: int, data_dir: str | Path, options: AnalysisOptions | None,
            lang: str) -> Request:
    """A build request (plain data: it crosses to the child)."""
    return (kind, str(store_path), int(session_id), str(data_dir), None if options is None else asdict(options), lang)

