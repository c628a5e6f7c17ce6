"""Queries of the clinical tables (migrations 2 and 3 of `sessions.store`), each change audited.

`Clinic` wraps a `Store` and shares its connection and lock. Every create and change also
appends an audit entry (who, when, old -> new), so the audit log can rebuild the session.
Trials, responses and safety events are never deleted (the schema's triggers refuse it);
a questionnaire correction is a new response that supersedes the earlier one.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller.errors import KneetuneError

from .models import Response, SafetyEvent, Session, SessionIn, Subject, SubjectIn, Trial
from .recording import relative_recording_path
from .store import Store, inserted_id, rollback

if TYPE_CHECKING:
    from .store import AuditEntry


class NotFound(KneetuneError, LookupError):
    """Nothing of that id is stored."""


class Conflict(KneetuneError, ValueError):
    """The change contradicts what is stored (a code in use, a trial already running)."""


class Clinic:
    """The clinic's data in one store: subjects, sessions, trials, questionnaire responses, safety events."""

    def __init__(self, store: Store):
        self.store = store
        self._db = store._db
        self._lock = store._lock

    # -- subjects ------------------------------------------------------------------------
    @staticmethod
    def _subject(r: sqlite3.Row) -> Subject:
        return Subject(**dict(r))

    def add_subject(self, s: SubjectIn, user: str) -> Subject:
        """Create a subject; `Conflict` if the code is taken."""
        with self._lock:
            try:
                cur = self._db.execute(
                    "INSERT INTO subjects (code, height_m, mass_kg, prosthetic_side, amputation_level, notes, "
                    "created_at, created_by) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (s.code, s.height_m, s.mass_kg, s.prosthetic_side, s.amputation_level, s.notes, time.time(), user))
            except sqlite3.IntegrityError:
                raise Conflict(f"subject code {s.code!r} is in use: choose another") from None
            subj = self.subject(inserted_id(cur))
        self.store.audit(user, "subject.create", None, s.model_dump(), applied=True, detail=f"subject {subj.id}")
        return subj

    def update_subject(self, subject_id: int, s: SubjectIn, user: str, reason: str = "") -> Subject:
        """Replace a subject's fields (audited old -> new)."""
        old = self.subject(subject_id)
        with self._lock:
            try:
                self._db.execute(
                    "UPDATE subjects SET code=?, height_m=?, mass_kg=?, prosthetic_side=?, amputation_level=?, "
                    "notes=? WHERE id=?", (s.code, s.height_m, s.mass_kg, s.prosthetic_side, s.amputation_level,
                                           s.notes, subject_id))
            except sqlite3.IntegrityError:
                raise Conflict(f"subject code {s.code!r} is in use: choose another") from None
        self.store.audit(user, "subject.update", SubjectIn(**old.model_dump(include=set(SubjectIn.model_fields)))
                         .model_dump(), s.model_dump(), applied=True, reason=reason, detail=f"subject {subject_id}")
        return self.subject(subject_id)

    def set_subject_notes(self, subject_id: int, text: str, user: str, reason: str = "") -> Subject:
        """Replace a subject's notes (audited old -> new; ``text`` checked by `models.NotesIn`)."""
        old = self.subject(subject_id)
        with self._lock:
            self._db.execute("UPDATE subjects SET notes = ?, notes_updated_at = ?, notes_updated_by = ? WHERE id = ?",
                             (text, time.time(), user, subject_id))
        self.store.audit(user, "subject.notes", old.notes, text, applied=True, reason=reason,
                         detail=f"subject {subject_id}")
        return self.subject(subject_id)

    def subject(self, subject_id: int) -> Subject:
        """The subject (`NotFound` if none)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM subjects WHERE id = ?", (subject_id,)).fetchone()
        if r is None:
            raise NotFound(f"no subject {subject_id}")
        return self._subject(r)

    def subjects(self) -> list[Subject]:
        """All subjects by code."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM subjects ORDER BY code").fetchall()
        return [self._subject(r) for r in rows]

    # -- sessions ------------------------------------------------------------------------
    @staticmethod
    def _session(r: sqlite3.Row) -> Session:
        d = dict(r)
        d["plan"] = json.loads(d["plan"])
        if d["start_humrac"] is not None:
            d["start_humrac"] = bool(d["start_humrac"])
        return Session(**d)

    def add_session(self, s: SessionIn, plan: dict[str, Any], therapist: str, plant: str,
                    start_mode: tuple[str, bool] | None = None) -> Session:
        """Open a session for ``s.subject_id`` with the expanded ``plan`` (`sessions.protocol.Plan` JSON);
        ``start_mode`` is the (impedance, humrac) running then, if known."""
        self.subject(s.subject_id)
        imp, humrac = start_mode if start_mode is not None else (None, None)
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO sessions (subject_id, started_at, therapist, plant, notes, plan, start_impedance, "
                "start_humrac) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (s.subject_id, time.time(), therapist, plant, s.notes, json.dumps(plan), imp,
                 None if humrac is None else int(humrac)))
        sess = self.session(inserted_id(cur))
        self.store.audit(therapist, "session.create", None,
                         {"subject_id": s.subject_id, "protocol": plan["protocol"]["id"],
                          "randomised": plan["randomised"], "blinded": plan["blinded"], "seed": plan["seed"],
                          "condition_order": plan["condition_order"]},
                         applied=True, detail=f"session {sess.id}")
        return sess

    def session(self, session_id: int) -> Session:
        """The session (`NotFound` if none)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM sessions WHERE id = ?", (session_id,)).fetchone()
        if r is None:
            raise NotFound(f"no session {session_id}")
        return self._session(r)

    def sessions(self, subject_id: int | None = None) -> list[Session]:
        """Sessions, newest first (of one subject if given)."""
        args: tuple[int, ...]
        sql, args = "SELECT * FROM sessions", ()
        if subject_id is not None:
            sql, args = sql + " WHERE subject_id = ?", (subject_id,)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY id DESC", args).fetchall()
        return [self._session(r) for r in rows]

    def set_session_notes(self, session_id: int, text: str, user: str, reason: str = "") -> Session:
        """Replace a session's notes, also after it closed (audited old -> new)."""
        old = self.session(session_id)
        with self._lock:
            self._db.execute("UPDATE sessions SET notes = ?, notes_updated_at = ?, notes_updated_by = ? WHERE id = ?",
                             (text, time.time(), user, session_id))
        self.store.audit(user, "session.notes", old.notes, text, applied=True, reason=reason,
                         detail=f"session {session_id}")
        return self.session(session_id)

    def close_session(self, session_id: int, user: str, reason: str = "", steps_left: Sequence[int] = ()) -> Session:
        """Mark the session closed (no more trials or responses); ``steps_left`` (1-based step numbers)
        not done when it ends early, with the ``reason`` (both audited)."""
        if self.session(session_id).closed_at is not None:
            return self.session(session_id)
        with self._lock:
            self._db.execute("UPDATE sessions SET closed_at = ? WHERE id = ? AND closed_at IS NULL",
                             (time.time(), session_id))
        early = f" ended early; steps not done: {', '.join(map(str, steps_left))}" if steps_left else ""
        self.store.audit(user, "session.close", None, None, reason=reason, applied=True,
                         detail=f"session {session_id}{early}")
        return self.session(session_id)

    # -- trials --------------------------------------------------------------------------
    @staticmethod
    def _trial(r: sqlite3.Row) -> Trial:
        d = dict(r)
        d["schedule"] = json.loads(d["schedule"])
        d["config"] = json.loads(d["config"])
        d["humrac"] = bool(d["humrac"])
        d["marks"] = {"estop": bool(d.pop("estop")), "gain_changes": d.pop("gain_changes")}
        return Trial(**d)

    def add_trial(self, session_id: int, step_index: int, condition: str, slot: int, control_mode: str,
                  impedance: str, humrac: bool, speed_m_s: float, config: dict[str, Any], user: str,
                  beside_tuning_job: int | None = None) -> Trial:
        """Record the start of a trial (status running) with its configuration snapshot.

        The row and its audit entry are one transaction: both are stored or neither. A trial started
        on the therapist's confirmation beside a running tuning job names the job in the entry.
        """
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                running = self._db.execute("SELECT id FROM trials WHERE status = 'running'").fetchone()
                if running is not None:
                    raise Conflict(f"trial {running['id']} is running: stop it first")
                cur = self._db.execute(
                    "INSERT INTO trials (session_id, step_index, condition, slot, control_mode, impedance, humrac, "
                    "speed_m_s, schedule, config, started_at, status, recording, started_by) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 'running', '', ?)",
                    (session_id, step_index, condition, slot, control_mode, impedance, int(humrac), speed_m_s,
                     json.dumps(config["schedule"]), json.dumps(config), time.time(), user))
                tid = inserted_id(cur)
                self._db.execute("UPDATE trials SET recording = ? WHERE id = ?", (relative_recording_path(tid), tid))
                new = {"control_mode": control_mode, "condition": condition, "slot": slot,
                       "schedule_version": config["schedule"]["version"]}
                if beside_tuning_job is not None:
                    new["beside_tuning_job"] = beside_tuning_job
                self.store.audit(user, "trial.start", None, new, applied=True,
                                 detail=f"session {session_id} trial {tid}")
                self._db.execute("COMMIT")
            except BaseException:
                rollback(self._db)
                raise
        t = self.trial(tid)
        self._set_aside_old_recording(t.recording)
        return t

    def _set_aside_old_recording(self, relative: str) -> None:
        """A recording of a reused trial id (a store made anew in the same data directory) is kept
        under another name, never overwritten or appended to."""
        path = Path(self.store.path).parent / relative
        if self.store.path != ":memory:" and path.exists():
            path.rename(path.with_name(f"{path.name}.set-aside-{int(time.time())}"))

    def end_trial(self, trial_id: int, status: str, user: str, reason: str = "") -> Trial:
        """Mark a running trial done or aborted (the row and its audit entry in one transaction)."""
        t = self.trial(trial_id)
        if t.status != "running":
            raise Conflict(f"trial {trial_id} is not running (it is {t.status})")
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute("UPDATE trials SET status = ?, ended_at = ? WHERE id = ?",
                                 (status, time.time(), trial_id))
                self.store.audit(user, "trial.stop", "running", status, applied=True, reason=reason,
                                 detail=f"session {t.session_id} trial {trial_id}")
                self._db.execute("COMMIT")
            except BaseException:
                rollback(self._db)
                raise
        return self.trial(trial_id)

    def mark_running_trial(self, *, estop: bool = False, gain_change: bool = False) -> Trial | None:
        """Mark the running trial (if any) with an e-stop or one more gain or mode change; the trial marked."""
        with self._lock:
            r = self._db.execute("SELECT id FROM trials WHERE status = 'running'").fetchone()
            if r is None:
                return None
            self._db.execute("UPDATE trials SET estop = MAX(estop, ?), gain_changes = gain_changes + ? WHERE id = ?",
                             (int(estop), int(gain_change), r["id"]))
        return self.trial(r["id"])

    def mark_trial_estop(self, trial_id: int) -> None:
        """Mark a trial as having seen an e-stop (found in its recording after it stopped)."""
        with self._lock:
            self._db.execute("UPDATE trials SET estop = 1 WHERE id = ?", (trial_id,))

    def accept_trial(self, trial_id: int, user: str, reason: str) -> Trial:
        """Count a finished trial as its step's walk although it was short or saw an e-stop (audited)."""
        t = self.trial(trial_id)
        if t.status != "done":
            raise Conflict(f"trial {trial_id} is {t.status}: only a finished trial can be accepted")
        if self.session(t.session_id).closed_at is not None:
            raise Conflict(f"session {t.session_id} is closed: its trials can no longer be accepted")
        with self._lock:
            self._db.execute("UPDATE trials SET accepted_by = ?, accept_reason = ? WHERE id = ?",
                             (user, reason, trial_id))
        self.store.audit(user, "trial.accept", None, {"marks": t.marks.model_dump()}, applied=True, reason=reason,
                         detail=f"session {t.session_id} trial {trial_id}")
        return self.trial(trial_id)

    def trial(self, trial_id: int) -> Trial:
        """The trial (`NotFound` if none)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM trials WHERE id = ?", (trial_id,)).fetchone()
        if r is None:
            raise NotFound(f"no trial {trial_id}")
        return self._trial(r)

    def trials(self, session_id: int) -> list[Trial]:
        """The trials of a session in the order they ran."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM trials WHERE session_id = ? ORDER BY id", (session_id,)).fetchall()
        return [self._trial(r) for r in rows]

    def running_trial(self) -> Trial | None:
        """The trial running now, if any (at most one, across sessions)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM trials WHERE status = 'running'").fetchone()
        return self._trial(r) if r else None

    # -- questionnaire responses ---------------------------------------------------------
    @staticmethod
    def _response(r: sqlite3.Row) -> Response:
        d = dict(r)
        d["presented"] = json.loads(d["presented"])
        d["answers"] = json.loads(d["answers"])
        return Response(**d)

    def add_response(self, session_id: int, step_index: int, condition: str, instrument_id: str,
                     instrument_version: int, mode_1: str, mode_2: str, presented: list[str],
                     answers: dict[str, Any], user: str) -> Response:
        """Store a (validated) response; one for the same step before it is superseded."""
        with self._lock:
            prev = self._db.execute(
                "SELECT id FROM questionnaire_responses WHERE session_id = ? AND step_index = ? ORDER BY id DESC",
                (session_id, step_index)).fetchone()
            cur = self._db.execute(
                "INSERT INTO questionnaire_responses (session_id, step_index, condition, instrument_id, "
                "instrument_version, mode_1, mode_2, presented, answers, supersedes, answered_at, entered_by) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (session_id, step_index, condition, instrument_id, instrument_version, mode_1, mode_2,
                 json.dumps(presented), json.dumps(answers), prev["id"] if prev else None, time.time(), user))
            r = self._db.execute("SELECT * FROM questionnaire_responses WHERE id = ?", (cur.lastrowid,)).fetchone()
        resp = self._response(r)
        self.store.audit(user, "questionnaire.response", None if prev is None else {"supersedes": prev["id"]},
                         answers, applied=True,
                         detail=f"session {session_id} step {step_index} {instrument_id} v{instrument_version}")
        return resp

    def responses(self, session_id: int, current_only: bool = True) -> list[Response]:
        """Responses of a session by step; with ``current_only`` the superseded ones are left out."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM questionnaire_responses WHERE session_id = ? ORDER BY id",
                                    (session_id,)).fetchall()
        out = [self._response(r) for r in rows]
        if current_only:
            superseded = {r.supersedes for r in out if r.supersedes is not None}
            out = [r for r in out if r.id not in superseded]
        return sorted(out, key=lambda r: (r.step_index, r.id))

    # -- safety events -------------------------------------------------------------------
    def add_safety_event(self, session_id: int | None, trial_id: int | None, kind: str, detail: str = "",
                         at: float | None = None) -> SafetyEvent:
        """Append a safety event."""
        with self._lock:
            cur = self._db.execute("INSERT INTO safety_events (session_id, trial_id, at, kind, detail) "
                                   "VALUES (?, ?, ?, ?, ?)", (session_id, trial_id, at or time.time(), kind, detail))
            r = self._db.execute("SELECT * FROM safety_events WHERE id = ?", (cur.lastrowid,)).fetchone()
        return SafetyEvent(**dict(r))

    def recent_safety_events(self, limit: int = 100) -> list[SafetyEvent]:
        """Safety events of every session and of none, newest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM safety_events ORDER BY at DESC, id DESC LIMIT ?",
                                    (limit,)).fetchall()
        return [SafetyEvent(**dict(r)) for r in rows]

    def safety_events(self, session_id: int) -> list[SafetyEvent]:
        """Safety events of a session, oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM safety_events WHERE session_id = ? ORDER BY at, id",
                                    (session_id,)).fetchall()
        return [SafetyEvent(**dict(r)) for r in rows]

    def audit_for_session(self, session_id: int) -> list[AuditEntry]:
        """The audit entries of a session (its own, its trials', its subject's corrections), oldest first, plus
        gain changes meanwhile."""
        sess = self.session(session_id)
        end = (sess.closed_at or time.time()) + 1   # the close's own entry is written just after closed_at
        entries = [e for e in self.store.audit_entries(limit=100000) if sess.started_at - 1 <= e.at <= end
                   and (e.detail.startswith(f"session {session_id} ") or e.detail == f"session {session_id}"
                        or (e.detail == f"subject {sess.subject_id}" and e.action != "subject.create")
                        or not e.detail.startswith(("session ", "subject ")))]
        return sorted(entries, key=lambda e: e.id)
