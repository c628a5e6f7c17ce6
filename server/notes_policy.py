"""Who reads free-text notes: therapists and admins only, like the reports that print them.

Subject and session notes are clinical free text (a patient's history, a remark about a session);
a viewer (a second screen that only watches) sees their presence, never their text: `withheld`
blanks the ``notes`` of a subject or session and the notes inside the audit entries that carry them
(`NOTE_ACTIONS`) for a role below therapist. The routes apply it where they return such data
(`/api/subjects`, `/api/sessions`, `/api/audit`).
"""

from __future__ import annotations

from typing import Any

from . import auth

#: What a viewer reads in place of a note's text.
WITHHELD = "(withheld: notes are for therapists)"
#: Audit actions whose old/new hold note text: a notes string, or a record with a ``notes`` field.
NOTE_ACTIONS = frozenset({"subject.create", "subject.update", "subject.notes", "session.create", "session.notes"})


def may_read_notes(role: str) -> bool:
    """True if ``role`` reads note text."""
    return auth.role_allows(role, "therapist")


def _blank(value: Any) -> Any:
    if isinstance(value, str):
        return WITHHELD if value else value
    if isinstance(value, dict) and value.get("notes"):
        return {**value, "notes": WITHHELD}
    return value


def withheld(role: str, value: Any) -> Any:
    """``value`` (a model dump, a dict with ``notes``, or a notes string) as ``role`` may read it."""
    return value if may_read_notes(role) else _blank(value)


def audit_value(role: str, action: str, value: Any) -> Any:
    """An audit entry's old or new as ``role`` may read it."""
    return value if action not in NOTE_ACTIONS else withheld(role, value)
