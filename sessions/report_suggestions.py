"""What the report says about suggested gains: each proposal of the session's tuning jobs that was applied.

A use (`sessions.tuning.TuningUse`) is recorded by ``PUT /api/gains`` when a change names its job:
the row gives the job, its mode, the predicted stance RMSE of the running schedule and of the
proposal (held-out seeds of the virtual patient), who applied it, when, the schedule version it
produced and the reason of its audit entry, and each field applied otherwise than proposed (the
prediction is the proposal's, not that of what ran).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .protocol import MODE_LABELS
from .report_text import Texts
from .tuning import TuningJob, TuningUse

if TYPE_CHECKING:
    from .store import AuditEntry


def _rmse(job: TuningJob, which: str, tx: Texts) -> str:
    p = ((job.result or {}).get("predicted") or {}).get(which) or {}
    r = p.get("stance_rmse_deg") or {}
    if r.get("mean") is None:
        return "-"
    return f"{tx.num(r['mean'], 2)} ± {tx.num(r.get('sd') or 0.0, 2)}"


def suggestion_rows(uses: list[tuple[TuningJob, TuningUse]], audit: list[AuditEntry], tx: Texts) -> list[list[str]]:
    """One row per applied suggestion, oldest first (the section's headers: `suggestion_headers`)."""
    reasons = {e.id: e.reason for e in audit}
    return [[str(job.id), MODE_LABELS.get(job.mode, job.mode), tx.count(job.done), _rmse(job, "start", tx),
             _rmse(job, "proposal", tx), tx.when(use.at), use.user_name, f"v{use.schedule_version}",
             " ".join(p for p in (reasons.get(use.audit_id, ""), _differs(use, tx)) if p)] for job, use in uses]


def _differs(use: TuningUse, tx: Texts) -> str:
    """The fields applied otherwise than proposed, in words ("" if applied as proposed)."""
    if not use.differs:
        return ""
    items = [f"{key.replace('state', tx('h_state') + ' ').replace('.', ' ')}: "
             f"{'-' if d['proposed'] is None else d['proposed']} → {d['applied']}" for key, d in use.differs.items()]
    return tx("suggest_differs", fields="; ".join(items))


def suggestion_headers(tx: Texts) -> list[str]:
    """Headers of `suggestion_rows`."""
    return [tx("h_job"), tx("h_control_mode"), tx("h_evaluations"), tx("h_pred_start"), tx("h_pred_proposal"),
            tx("h_applied_at"), tx("h_applied_by"), tx("h_version"), tx("h_reason")]


def suggestions_summary(uses: list[tuple[TuningJob, TuningUse]], tx: Texts) -> str:
    """The first page's line: which suggestions were used, or none."""
    if not uses:
        return tx("suggest_none")
    return "; ".join(tx("suggest_used", job=job.id, mode=MODE_LABELS.get(job.mode, job.mode), who=use.user_name,
                        when=tx.when(use.at), version=use.schedule_version) for job, use in uses)
