"""``/api/subjects``: pseudonymous subjects (code and anthropometrics; no names; notes withheld from viewers:
`server.notes_policy`)."""

from __future__ import annotations

from fastapi import APIRouter, status
from pydantic import BaseModel, Field

from sessions.models import NotesIn, Subject, SubjectIn

from ..deps import ClinicDep, TherapistDep, ViewerDep
from ..notes_policy import may_read_notes, withheld

router = APIRouter(prefix="/api/subjects", tags=["subjects"])


class SubjectUpdate(BaseModel):
    """A change of a subject, with the reason kept in the audit log."""

    subject: SubjectIn
    reason: str = Field(min_length=1, max_length=500, description="why the record changes")


def _readable(role: str, subject: Subject) -> Subject:
    return subject if may_read_notes(role) else subject.model_copy(update={"notes": withheld(role, subject.notes)})


@router.get("", summary="all subjects, by code")
def list_subjects(user: ViewerDep, clinic: ClinicDep) -> list[Subject]:
    return [_readable(user.role, s) for s in clinic.subjects()]


@router.post("", status_code=status.HTTP_201_CREATED, summary="create a subject")
def create_subject(body: SubjectIn, user: TherapistDep, clinic: ClinicDep) -> Subject:
    return clinic.add_subject(body, user.name)


@router.get("/{subject_id}", summary="one subject")
def get_subject(subject_id: int, user: ViewerDep, clinic: ClinicDep) -> Subject:
    return _readable(user.role, clinic.subject(subject_id))


@router.put("/{subject_id}", summary="correct a subject (audited, with a reason)")
def update_subject(subject_id: int, body: SubjectUpdate, user: TherapistDep, clinic: ClinicDep) -> Subject:
    return clinic.update_subject(subject_id, body.subject, user.name, body.reason)


@router.put("/{subject_id}/notes", summary="replace a subject's notes (audited)")
def put_subject_notes(subject_id: int, body: NotesIn, user: TherapistDep, clinic: ClinicDep) -> Subject:
    return clinic.set_subject_notes(subject_id, body.text, user.name, body.reason)
