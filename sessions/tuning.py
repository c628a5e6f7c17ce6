"""Suggested-gains jobs (migration 6 of `sessions.store`): their state, progress, result and uses.

A job is one in-silico tuning study (`controller.tune.run_study`) on the virtual patient scaled to a
session's subject. The dashboard's child process writes its progress and result here, so a server
restart keeps finished results; `TuningJobs.interrupt_running` marks a job that was running when the
server died. A proposal is never applied by its job: the therapist reviews it and sends it through
``PUT /api/gains``, which records the use (`TuningJobs.add_use`: job, audit entry, who, when, the
schedule version it produced) for the session report.

Several processes open the same SQLite file (WAL): each write here is one statement or one transaction.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from typing import Any

from .clinic import Conflict, NotFound
from .store import Store, inserted_id, rollback

#: States of a job; only ``running`` changes (once, to one of the others).
STATES = ("running", "done", "cancelled", "failed", "interrupted")
ENDED = STATES[1:]


@dataclass(frozen=True)
class TuningJob:
    """One suggested-gains job; ``result`` is `run_study`'s JSON dict once it ended (None before)."""

    id: int
    session_id: int
    subject_id: int
    mode: str
    options: dict[str, Any]
    state: str
    created_at: float
    created_by: str
    ended_at: float | None
    phase: str
    done: int
    total: int
    best_cost: float | None
    updated_at: float | None
    cancel_by: str | None
    result: dict[str, Any] | None
    error: str

    @property
    def proposal(self) -> dict[str, Any] | None:
        """The proposed schedule change (tuned fields per state), or None."""
        return (self.result or {}).get("proposal")


@dataclass(frozen=True)
class TuningUse:
    """A proposal of a job applied as a gain change; ``differs``: ``{"state1.K": {"proposed", "applied"}}`` for
    each field the change set otherwise than the proposal (``proposed`` None: a field the proposal left alone)."""

    id: int
    job_id: int
    audit_id: int
    at: float
    user_name: str
    schedule_version: int
    differs: dict[str, dict[str, Any]]

    @classmethod
    def of(cls, r: sqlite3.Row) -> TuningUse:
        """From a ``tuning_uses`` row."""
        return cls(**{**dict(r), "differs": json.loads(r["differs"] or "{}")})


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(a)))
    return a == b


def proposal_differences(proposal: dict[str, Any], before: dict[str, Any],
                         applied: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """How the ``applied`` schedule (JSON) differs from ``proposal`` applied on ``before``: each proposed field set
    to another value and each other field changed too, ``{"stateN.field": {"proposed", "applied"}}``."""
    out = {}
    for state in ("state1", "state2", "state3", "state4"):
        prop, old, new = proposal.get(state) or {}, before.get(state) or {}, applied.get(state) or {}
        for name in sorted(set(new) | set(prop)):
            if name in prop:
                if not _same(prop[name], new.get(name)):
                    out[f"{state}.{name}"] = {"proposed": prop[name], "applied": new.get(name)}
            elif old.get(name) != new.get(name):
                out[f"{state}.{name}"] = {"proposed": None, "applied": new.get(name)}
    return out


class TuningJobs:
    """The tuning jobs of one store (shares its connection and lock, like `sessions.clinic.Clinic`)."""

    def __init__(self, store: Store):
        self.store = store
        self._db = store._db
        self._lock = store._lock

    @staticmethod
    def _job(r: sqlite3.Row) -> TuningJob:
        d = dict(r)
        d["options"] = json.loads(d["options"])
        d["result"] = json.loads(d["result"]) if d["result"] else None
        return TuningJob(**d)

    def add(self, session_id: int, subject_id: int, mode: str, options: dict[str, Any], user: str) -> TuningJob:
        """A new running job (`Conflict` naming the running one if another runs).

        Its optuna study is named ``job-<id>-<created, Unix s>`` in ``options["study_name"]``: unique in
        the data directory's ``tuning.db`` even when a new store file starts its ids at 1 again.
        """
        now = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                cur = self._db.execute(
                    "INSERT INTO tuning_jobs (session_id, subject_id, mode, options, state, created_at, created_by) "
                    "VALUES (?, ?, ?, ?, 'running', ?, ?)",
                    (session_id, subject_id, mode, json.dumps(options), now, user))
                named = {**options, "study_name": f"job-{cur.lastrowid}-{int(now)}"}
                self._db.execute("UPDATE tuning_jobs SET options = ? WHERE id = ?", (json.dumps(named), cur.lastrowid))
                self._db.execute("COMMIT")
            except BaseException as exc:
                rollback(self._db)
                if not isinstance(exc, sqlite3.IntegrityError):
                    raise
                running = self.running()
                raise Conflict(f"tuning job {running.id if running else '?'} is running: wait for it to finish or "
                               "cancel it, then start again") from None
        return self.job(inserted_id(cur))

    def job(self, job_id: int) -> TuningJob:
        """The job (`NotFound` if none)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM tuning_jobs WHERE id = ?", (job_id,)).fetchone()
        if r is None:
            raise NotFound(f"no tuning job {job_id}")
        return self._job(r)

    def jobs(self, session_id: int | None = None, limit: int = 50) -> list[TuningJob]:
        """Jobs newest first (of one session if given)."""
        sql, args = "SELECT * FROM tuning_jobs", []
        if session_id is not None:
            sql, args = sql + " WHERE session_id = ?", [session_id]
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY id DESC LIMIT ?", [*args, limit]).fetchall()
        return [self._job(r) for r in rows]

    def running(self) -> TuningJob | None:
        """The running job, if any (at most one)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM tuning_jobs WHERE state = 'running'").fetchone()
        return self._job(r) if r else None

    def progress(self, job_id: int, phase: str, done: int, total: int, best_cost: float | None) -> None:
        """Progress of a running job (nothing if it ended meanwhile)."""
        with self._lock:
            self._db.execute("UPDATE tuning_jobs SET phase = ?, done = ?, total = ?, best_cost = ?, updated_at = ? "
                             "WHERE id = ? AND state = 'running'", (phase, done, total, best_cost, time.time(), job_id))

    def finish(self, job_id: int, state: str, result: dict[str, Any] | None = None, error: str = "") -> bool:
        """End a running job in ``state`` (one of `ENDED`); False if it had ended already."""
        if state not in ENDED:
            raise ValueError(f"state must be one of {', '.join(ENDED)}, got {state!r}")
        with self._lock:
            cur = self._db.execute(
                "UPDATE tuning_jobs SET state = ?, ended_at = ?, result = COALESCE(?, result), error = ?, "
                "phase = ? WHERE id = ? AND state = 'running'",
                (state, time.time(), None if result is None else json.dumps(result), error, state, job_id))
        return cur.rowcount == 1

    def request_cancel(self, job_id: int, user: str) -> TuningJob:
        """Note who cancels a running job (`Conflict` if it ended or a cancel was asked already)."""
        job = self.job(job_id)
        if job.state != "running":
            raise Conflict(f"tuning job {job_id} is {job.state}: only a running job can be cancelled")
        with self._lock:
            cur = self._db.execute("UPDATE tuning_jobs SET cancel_by = ?, phase = 'cancelling' "
                                   "WHERE id = ? AND state = 'running' AND cancel_by IS NULL", (user, job_id))
        if cur.rowcount != 1:
            again = self.job(job_id)
            raise Conflict(f"tuning job {job_id} is being cancelled already (by {again.cancel_by})"
                           if again.state == "running" else
                           f"tuning job {job_id} is {again.state}: only a running job can be cancelled")
        return self.job(job_id)

    def interrupt_running(self) -> list[int]:
        """Mark every running job interrupted (at server start: their process died with the server)."""
        with self._lock:
            ids = [r["id"] for r in self._db.execute("SELECT id FROM tuning_jobs WHERE state = 'running'")]
        for i in ids:
            self.finish(i, "interrupted", error="the server stopped while the job ran: start it again")
        return ids

    # -- uses ----------------------------------------------------------------------------
    def add_use(self, job_id: int, audit_id: int, user: str, schedule_version: int,
                differs: dict[str, dict[str, Any]] | None = None) -> TuningUse:
        """Record that a job's proposal became the gain change of audit entry ``audit_id`` (``differs``: see
        `TuningUse`)."""
        with self._lock:
            cur = self._db.execute("INSERT INTO tuning_uses (job_id, audit_id, at, user_name, schedule_version, "
                                   "differs) VALUES (?, ?, ?, ?, ?, ?)",
                                   (job_id, audit_id, time.time(), user, schedule_version, json.dumps(differs or {})))
            r = self._db.execute("SELECT * FROM tuning_uses WHERE id = ?", (cur.lastrowid,)).fetchone()
        return TuningUse.of(r)

    def uses_of(self, job_id: int) -> list[TuningUse]:
        """The uses of one job's proposal, oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM tuning_uses WHERE job_id = ? ORDER BY id", (job_id,)).fetchall()
        return [TuningUse.of(r) for r in rows]

    def uses(self, session_id: int) -> list[tuple[TuningJob, TuningUse]]:
        """Uses of the session's jobs, oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT u.* FROM tuning_uses u JOIN tuning_jobs j ON j.id = u.job_id "
                                    "WHERE j.session_id = ? ORDER BY u.id", (session_id,)).fetchall()
        return [(self.job(r["job_id"]), TuningUse.of(r)) for r in rows]
