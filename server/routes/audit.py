"""``/api/audit``: the append-only log of every change, newest first (note text withheld from viewers:
`server.notes_policy`)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel

from ..deps import StoreDep, ViewerDep
from ..notes_policy import audit_value

router = APIRouter(prefix="/api/audit", tags=["audit"])


class AuditPublic(BaseModel):
    """One change: who, when (Unix time, s), old -> new, why, and whether the controller applied it.

    ``status``: ``applied``, ``refused``, ``unconfirmed`` (sent, no answer in time) or ``pending``
    (written before sending; it stays so when the outcome could not be written).
    """

    id: int
    at: float
    user: str
    action: str
    old: Any
    new: Any
    reason: str
    applied: bool
    detail: str
    status: str


@router.get("", summary="the audit log, newest first")
def get_audit(user: ViewerDep, store: StoreDep,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              before: Annotated[int | None, Query(ge=1, le=2**62, description="entries older than this id")] = None,
              action: Annotated[str | None, Query(max_length=40)] = None) -> list[AuditPublic]:
    return [AuditPublic(id=e.id, at=e.at, user=e.user_name, action=e.action,
                        old=audit_value(user.role, e.action, e.old), new=audit_value(user.role, e.action, e.new),
                        reason=e.reason, applied=e.applied, detail=e.detail, status=e.status)
            for e in store.audit_entries(limit, before, action)]
