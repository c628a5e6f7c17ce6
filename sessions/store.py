"""The session store: one SQLite file (WAL, foreign keys on) with a versioned schema.

The schema grows by appending to `MIGRATIONS`; ``PRAGMA user_version`` records how many have
run, so opening an older file brings it up to date and a newer file is refused. Tables so far:

* ``users``: dashboard accounts (argon2 hash, role);
* ``login_sessions``: browser sessions, keyed by the SHA-256 of the cookie token (the token
  itself is never stored), with their CSRF token (both tables queried by the dashboard's
  `server.accounts`);
* ``audit``: the append-only log of every change (triggers refuse DELETE, and UPDATE except
  the one step of a ``pending`` entry to its outcome: a change to the controller is written
  before it is sent, then marked ``applied``, ``refused`` or ``unconfirmed``);
* clinical tables (`sessions.clinic`); each account's UI language; marks on trials;
* ``tuning_jobs`` and ``tuning_uses``: suggested-gains jobs and the gain changes made from them,
  with how a change differed from its proposal (`sessions.tuning`).

One `Store` is shared by the server's threads; a lock serialises its single connection.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.errors import KneetuneError

#: Schema steps, oldest first. Never edit a released step: append a new one.
MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE users (
        id            INTEGER PRIMARY KEY,
        name          TEXT NOT NULL UNIQUE COLLATE NOCASE,
        role          TEXT NOT NULL CHECK (role IN ('viewer', 'therapist', 'admin')),
        password_hash TEXT NOT NULL,
        created_at    REAL NOT NULL
    );
    CREATE TABLE login_sessions (
        token_sha256  TEXT PRIMARY KEY,
        user_id       INTEGER NOT NULL REFERENCES users(id) ON DELETE CASCADE,
        csrf_token    TEXT NOT NULL,
        created_at    REAL NOT NULL,
        expires_at    REAL NOT NULL
    );
    CREATE INDEX login_sessions_user ON login_sessions(user_id);
    CREATE TABLE audit (
        id         INTEGER PRIMARY KEY AUTOINCREMENT,
        at         REAL NOT NULL,
        user_name  TEXT NOT NULL,
        action     TEXT NOT NULL,
        old        TEXT,
        new        TEXT,
        reason     TEXT NOT NULL DEFAULT '',
        applied    INTEGER NOT NULL CHECK (applied IN (0, 1)),
        detail     TEXT NOT NULL DEFAULT ''
    );
    CREATE TRIGGER audit_no_update BEFORE UPDATE ON audit
        BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
    CREATE TRIGGER audit_no_delete BEFORE DELETE ON audit
        BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
    """,
    # 2: clinical sessions (queries in sessions.clinic). Subjects are pseudonymous:
    # no name column, and no name-to-code key is kept by kneetune.
    """
    CREATE TABLE subjects (
        id               INTEGER PRIMARY KEY,
        code             TEXT NOT NULL UNIQUE COLLATE NOCASE,
        height_m         REAL NOT NULL CHECK (height_m BETWEEN 0.5 AND 2.5),
        mass_kg          REAL NOT NULL CHECK (mass_kg BETWEEN 20 AND 300),
        prosthetic_side  TEXT NOT NULL CHECK (prosthetic_side IN ('left', 'right')),
        amputation_level TEXT NOT NULL,
        notes            TEXT NOT NULL DEFAULT '',
        created_at       REAL NOT NULL,
        created_by       TEXT NOT NULL
    );
    CREATE TABLE sessions (
        id          INTEGER PRIMARY KEY,
        subject_id  INTEGER NOT NULL REFERENCES subjects(id) ON DELETE RESTRICT,
        started_at  REAL NOT NULL,
        closed_at   REAL,
        therapist   TEXT NOT NULL,
        plant       TEXT NOT NULL,
        notes       TEXT NOT NULL DEFAULT '',
        plan        TEXT NOT NULL
    );
    CREATE INDEX sessions_subject ON sessions(subject_id);
    CREATE TABLE trials (
        id            INTEGER PRIMARY KEY,
        session_id    INTEGER NOT NULL REFERENCES sessions(id) ON DELETE RESTRICT,
        step_index    INTEGER NOT NULL,
        condition     TEXT NOT NULL,
        slot          INTEGER NOT NULL,
        control_mode  TEXT NOT NULL,
        impedance     TEXT NOT NULL CHECK (impedance IN ('viscimp', 'neurimp')),
        humrac        INTEGER NOT NULL CHECK (humrac IN (0, 1)),
        speed_m_s     REAL NOT NULL,
        schedule      TEXT NOT NULL,
        config        TEXT NOT NULL,
        started_at    REAL NOT NULL,
        ended_at      REAL,
        status        TEXT NOT NULL CHECK (status IN ('running', 'done', 'aborted')),
        recording     TEXT NOT NULL,
        started_by    TEXT NOT NULL
    );
    CREATE INDEX trials_session ON trials(session_id);
    CREATE TRIGGER trials_no_delete BEFORE DELETE ON trials
        BEGIN SELECT RAISE(ABORT, 'trials are a clinical record: they cannot be deleted'); END;
    CREATE TABLE questionnaire_responses (
        id                 INTEGER PRIMARY KEY,
        session_id         INTEGER NOT NULL REFERENCES sessions(id) ON DELETE RESTRICT,
        step_index         INTEGER NOT NULL,
        condition          TEXT NOT NULL,
        instrument_id      TEXT NOT NULL,
        instrument_version INTEGER NOT NULL,
        mode_1             TEXT NOT NULL,
        mode_2             TEXT NOT NULL,
        presented          TEXT NOT NULL,
        answers            TEXT NOT NULL,
        supersedes         INTEGER REFERENCES questionnaire_responses(id),
        answered_at        REAL NOT NULL,
        entered_by         TEXT NOT NULL
    );
    CREATE INDEX responses_session ON questionnaire_responses(session_id);
    CREATE TRIGGER responses_no_update BEFORE UPDATE ON questionnaire_responses
        BEGIN SELECT RAISE(ABORT, 'responses are append-only: enter a correcting response'); END;
    CREATE TRIGGER responses_no_delete BEFORE DELETE ON questionnaire_responses
        BEGIN SELECT RAISE(ABORT, 'responses are append-only: enter a correcting response'); END;
    CREATE TABLE safety_events (
        id          INTEGER PRIMARY KEY,
        session_id  INTEGER REFERENCES sessions(id) ON DELETE RESTRICT,
        trial_id    INTEGER REFERENCES trials(id) ON DELETE RESTRICT,
        at          REAL NOT NULL,
        kind        TEXT NOT NULL,
        detail      TEXT NOT NULL DEFAULT ''
    );
    CREATE TRIGGER safety_no_update BEFORE UPDATE ON safety_events
        BEGIN SELECT RAISE(ABORT, 'safety events are append-only'); END;
    CREATE TRIGGER safety_no_delete BEFORE DELETE ON safety_events
        BEGIN SELECT RAISE(ABORT, 'safety events are append-only'); END;
    """,
    # 3: who last edited the notes of a subject or a session, and when (the texts stay in the audit log).
    """
    ALTER TABLE subjects ADD COLUMN notes_updated_at REAL;
    ALTER TABLE subjects ADD COLUMN notes_updated_by TEXT NOT NULL DEFAULT '';
    ALTER TABLE sessions ADD COLUMN notes_updated_at REAL;
    ALTER TABLE sessions ADD COLUMN notes_updated_by TEXT NOT NULL DEFAULT '';
    """,
    # 4: each account's language ('': the browser's); what happened during a trial (an e-stop, gain or mode changes)
    # and whether the therapist accepted a trial that would otherwise leave its step due.
    """
    ALTER TABLE users ADD COLUMN language TEXT NOT NULL DEFAULT '' CHECK (language IN ('', 'en', 'de'));
    ALTER TABLE trials ADD COLUMN estop INTEGER NOT NULL DEFAULT 0 CHECK (estop IN (0, 1));
    ALTER TABLE trials ADD COLUMN gain_changes INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE trials ADD COLUMN accepted_by TEXT;
    ALTER TABLE trials ADD COLUMN accept_reason TEXT NOT NULL DEFAULT '';
    """,
    # 5: audit before apply. ``status`` of an entry: pending (written, not yet sent or not yet
    # answered), applied, refused, unconfirmed (sent, the controller did not answer in time).
    # Only a pending entry may change, once, and only its status, applied flag and detail (and
    # ``new`` if it was null: what a tare measured is known only at its end).
    """
    ALTER TABLE audit ADD COLUMN status TEXT NOT NULL DEFAULT 'applied'
        CHECK (status IN ('pending', 'applied', 'refused', 'unconfirmed'));
    DROP TRIGGER audit_no_update;
    UPDATE audit SET status = 'refused' WHERE applied = 0;
    CREATE TRIGGER audit_no_update BEFORE UPDATE ON audit
        WHEN NOT (OLD.status = 'pending' AND NEW.status IN ('applied', 'refused', 'unconfirmed')
                  AND NEW.id = OLD.id AND NEW.at = OLD.at AND NEW.user_name = OLD.user_name
                  AND NEW.action = OLD.action AND NEW.old IS OLD.old AND (NEW.new IS OLD.new OR OLD.new = 'null')
                  AND NEW.reason = OLD.reason AND NEW.applied = (NEW.status = 'applied'))
        BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
    """,
    # 6: suggested gains (`sessions.tuning`): in-silico tuning jobs on a session's subject, at most one
    # running (the partial unique index), and each use of a proposal: the gain change (audit entry) it
    # became, never deleted or changed.
    """
    CREATE TABLE tuning_jobs (
        id           INTEGER PRIMARY KEY,
        session_id   INTEGER NOT NULL REFERENCES sessions(id) ON DELETE RESTRICT,
        subject_id   INTEGER NOT NULL REFERENCES subjects(id) ON DELETE RESTRICT,
        mode         TEXT NOT NULL,
        options      TEXT NOT NULL,
        state        TEXT NOT NULL CHECK (state IN ('running', 'done', 'cancelled', 'failed', 'interrupted')),
        created_at   REAL NOT NULL,
        created_by   TEXT NOT NULL,
        ended_at     REAL,
        phase        TEXT NOT NULL DEFAULT 'starting',
        done         INTEGER NOT NULL DEFAULT 0,
        total        INTEGER NOT NULL DEFAULT 0,
        best_cost    REAL,
        updated_at   REAL,
        cancel_by    TEXT,
        result       TEXT,
        error        TEXT NOT NULL DEFAULT ''
    );
    CREATE UNIQUE INDEX tuning_jobs_one_running ON tuning_jobs(state) WHERE state = 'running';
    CREATE TABLE tuning_uses (
        id               INTEGER PRIMARY KEY,
        job_id           INTEGER NOT NULL REFERENCES tuning_jobs(id) ON DELETE RESTRICT,
        audit_id         INTEGER NOT NULL REFERENCES audit(id),
        at               REAL NOT NULL,
        user_name        TEXT NOT NULL,
        schedule_version INTEGER NOT NULL
    );
    CREATE INDEX tuning_uses_job ON tuning_uses(job_id);
    CREATE TRIGGER tuning_uses_no_update BEFORE UPDATE ON tuning_uses
        BEGIN SELECT RAISE(ABORT, 'uses of a suggestion are a clinical record'); END;
    CREATE TRIGGER tuning_uses_no_delete BEFORE DELETE ON tuning_uses
        BEGIN SELECT RAISE(ABORT, 'uses of a suggestion are a clinical record'); END;
    """,
    # 7: how an applied change differed from its job's proposal (`sessions.tuning.TuningUse.differs`)
    """
    ALTER TABLE tuning_uses ADD COLUMN differs TEXT NOT NULL DEFAULT '{}';
    """,
    # 8: the mode a session started with, so that closing it may return there (NULL: unknown).
    """
    ALTER TABLE sessions ADD COLUMN start_impedance TEXT CHECK (start_impedance IN ('viscimp', 'neurimp'));
    ALTER TABLE sessions ADD COLUMN start_humrac INTEGER CHECK (start_humrac IN (0, 1));
    """,
)


def inserted_id(cur: sqlite3.Cursor) -> int:
    """The rowid of the row ``cur`` inserted (`sqlite3.Cursor.lastrowid` is None only before any insert)."""
    if cur.lastrowid is None:
        raise sqlite3.InterfaceError("the statement inserted no row")
    return cur.lastrowid


def rollback(db: sqlite3.Connection) -> None:
    """Roll back the open transaction, if SQLite kept one: a failed ``COMMIT`` on a full disk has already
    ended it, and the rollback's own error ("no transaction is active") must not hide the disk's."""
    if db.in_transaction:
        db.execute("ROLLBACK")


class StoreError(KneetuneError):
    """The store file cannot be used (newer schema, not a kneetune store)."""


@dataclass(frozen=True)
class AuditEntry:
    """One line of the audit log; ``old`` and ``new`` are JSON values (or None).

    ``status``: ``pending`` (written before the change was sent; it stays so if the outcome
    could not be written), ``applied``, ``refused`` or ``unconfirmed``.
    """

    id: int
    at: float
    user_name: str
    action: str
    old: Any
    new: Any
    reason: str
    applied: bool
    detail: str
    status: str = "applied"


#: An audit entry `Store.audit_later` holds: (at, user, action, old, new, status, reason, detail).
DeferredEntry = tuple[float, str, str, Any, Any, str, str, str]


class Store:
    """The SQLite store at ``path`` (created and migrated on open).

    Parameters
    ----------
    path : str or Path
        The database file; its directory is created if missing. ``":memory:"`` for tests.
    """

    def __init__(self, path: str | Path):
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = str(path)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10)
        self._db.row_factory = sqlite3.Row
        self._lock = threading.RLock()
        self._deferred: list[DeferredEntry] = []   # audit entries a full disk refused (`audit_later`)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._migrate()

    # -- schema --------------------------------------------------------------------------
    def schema_version(self) -> int:
        """Number of `MIGRATIONS` applied to this file."""
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        with self._lock:
            have = self.schema_version()
            if have > len(MIGRATIONS):
                raise StoreError(f"{self.path} has schema version {have}, newer than this kneetune "
                                 f"({len(MIGRATIONS)}): upgrade kneetune")
            for i in range(have, len(MIGRATIONS)):
                # executescript commits first; the version bump is in the same script.
                self._db.executescript(f"BEGIN;\n{MIGRATIONS[i]}\nPRAGMA user_version = {i + 1};\nCOMMIT;")

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._db.close()

    # -- audit ---------------------------------------------------------------------------
    def audit(self, user_name: str, action: str, old: Any, new: Any, *, applied: bool,
              reason: str = "", detail: str = "") -> AuditEntry:
        """Append one entry; ``old`` and ``new`` are stored as JSON.

        Raises `sqlite3.Error` (e.g. the disk is full) when it cannot be written.
        """
        return self._append_audit(user_name, action, old, new, "applied" if applied else "refused", reason, detail)

    def audit_pending(self, user_name: str, action: str, old: Any, new: Any, *, reason: str = "",
                      detail: str = "") -> AuditEntry:
        """Append a ``pending`` entry for a change about to be sent (`audit_outcome` completes it)."""
        return self._append_audit(user_name, action, old, new, "pending", reason, detail)

    def audit_outcome(self, entry_id: int, status: str, detail: str = "", new: Any = None) -> None:
        """Mark a pending entry ``applied``, ``refused`` or ``unconfirmed`` (once; `sqlite3.Error` if not).

        ``new`` fills in the new value of an entry written with none (e.g. what a tare measured).
        """
        with self._lock:
            cur = self._db.execute("UPDATE audit SET status = ?, applied = ?, detail = ?, "
                                   "new = CASE WHEN new = 'null' THEN ? ELSE new END "
                                   "WHERE id = ? AND status = 'pending'",
                                   (status, int(status == "applied"), detail, json.dumps(new), entry_id))
        if cur.rowcount != 1:
            raise sqlite3.IntegrityError(f"audit entry {entry_id} is not pending")

    def audit_later(self, user_name: str, action: str, old: Any, new: Any, *, status: str,
                    reason: str = "", detail: str = "") -> None:
        """Keep an entry that could not be written (a full disk) in memory; the next write stores it.

        Only for what must happen whatever the disk (latching the e-stop); its time is kept.
        """
        with self._lock:
            self._deferred.append((time.time(), user_name, action, old, new, status, reason, detail))

    def flush_deferred(self) -> int:
        """Write entries kept by `audit_later`; returns how many are still waiting."""
        with self._lock:
            while self._deferred:
                at, *rest = self._deferred[0]
                try:
                    self._insert_audit(at, *rest)
                except sqlite3.Error:
                    break
                self._deferred.pop(0)
            return len(self._deferred)

    def deferred_entries(self) -> list[DeferredEntry]:
        """Entries `audit_later` still holds: (at, user, action, old, new, status, reason, detail)."""
        with self._lock:
            return list(self._deferred)

    def _insert_audit(self, at: float, user_name: str, action: str, old: Any, new: Any, status: str, reason: str,
                      detail: str) -> int:
        cur = self._db.execute(
            "INSERT INTO audit (at, user_name, action, old, new, reason, applied, detail, status) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (at, user_name, action, json.dumps(old), json.dumps(new), reason, int(status == "applied"), detail,
             status))
        return inserted_id(cur)

    def _append_audit(self, user_name: str, action: str, old: Any, new: Any, status: str, reason: str,
                      detail: str) -> AuditEntry:
        at = time.time()
        applied = status == "applied"
        with self._lock:
            if self._deferred:
                self.flush_deferred()
            entry_id = self._insert_audit(at, user_name, action, old, new, status, reason, detail)
        return AuditEntry(entry_id, at, user_name, action, old, new, reason, applied, detail, status)

    def audit_entries(self, limit: int = 100, before_id: int | None = None,
                      action: str | None = None) -> list[AuditEntry]:
        """Entries newest first: at most ``limit``, older than ``before_id``, of ``action`` if given."""
        sql = "SELECT * FROM audit WHERE id < ?"
        args: list[Any] = [before_id if before_id is not None else 2**62]
        if action is not None:
            sql += " AND action = ?"
            args.append(action)
        sql += " ORDER BY id DESC LIMIT ?"
        args.append(limit)
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [AuditEntry(r["id"], r["at"], r["user_name"], r["action"], json.loads(r["old"]),
                           json.loads(r["new"]), r["reason"], bool(r["applied"]), r["detail"], r["status"])
                for r in rows]


#: File name of the store inside the data directory.
DB_FILENAME = "kneetune.sqlite3"


def open_store(data_dir: str | Path) -> Store:
    """The store of a data directory (``<data_dir>/kneetune.sqlite3``)."""
    return Store(Path(data_dir) / DB_FILENAME)
