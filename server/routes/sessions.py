"""``/api/sessions`` and ``/api/protocols``: sessions, their plan (protocol and order) and progress."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel, ConfigDict, Field

from sessions.clinic import Clinic
from sessions.instruments import load_instruments
from sessions.models import NotesIn, Session, SessionIn
from sessions.protocol import MODE_LABELS, Protocol, load_protocols, make_plan, plan_from_json, progress
from sessions.recorder import read_status

from ..deps import (
    ClinicDep,
    CommandLockDep,
    ControllerDep,
    ControllerLink,
    DataDirDep,
    SettingsDep,
    StoreDep,
    TherapistDep,
    ViewerDep,
)
from ..notes_policy import may_read_notes, withheld
from .commands import applied_config, reason_missing, switch_mode

router = APIRouter(tags=["sessions"])


@router.get("/api/protocols", summary="built-in and custom protocols")
def list_protocols(_: ViewerDep, data_dir: DataDirDep) -> list[Protocol]:
    return list(load_protocols(data_dir).values())


@router.get("/api/sessions", summary="sessions, newest first")
def list_sessions(user: ViewerDep, clinic: ClinicDep,
                  subject_id: Annotated[int | None, Query(ge=1)] = None) -> list[Session]:
    return [s if may_read_notes(user.role) else s.model_copy(update={"notes": withheld(user.role, s.notes)})
            for s in clinic.sessions(subject_id)]


@router.post("/api/sessions", status_code=status.HTTP_201_CREATED, summary="open a session with a protocol")
def create_session(body: SessionIn, user: TherapistDep, clinic: ClinicDep, data_dir: DataDirDep,
                   settings: SettingsDep, ctl: ControllerDep) -> Session:
    protocols = load_protocols(data_dir)
    if body.protocol_id not in protocols:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": "unknown protocol, nothing created",
            "problems": [{"field": "protocol_id", "value": body.protocol_id, "bound": " | ".join(sorted(protocols)),
                          "message": f"protocol_id must be one of {', '.join(sorted(protocols))}"}]})
    protocol = protocols[body.protocol_id]
    if not any(i == protocol.instrument for i, _ in load_instruments(data_dir)):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": "the protocol names a questionnaire that does not exist, nothing created",
            "problems": [{"field": "protocol_id", "value": body.protocol_id, "bound": None,
                          "message": f"protocol {protocol.id} asks instrument {protocol.instrument!r}, which is "
                                     "neither built in nor in <data dir>/instruments: fix the protocol file"}]})
    plan = make_plan(protocol, body.randomise, body.blinded, body.seed)
    plant = f"{settings.plant}:{settings.plant_detail}" if settings.plant_detail else settings.plant
    return clinic.add_session(body, plan.model_dump(mode="json"), user.name, plant, _running_mode(ctl))


def _running_mode(ctl: ControllerLink) -> tuple[str, bool] | None:
    """(impedance, humrac) the controller runs; None while it has published no configuration."""
    try:
        cfg = applied_config(ctl)
    except HTTPException:
        return None
    return cfg.schedule.impedance, cfg.humrac_enabled


def session_state(clinic: Clinic, session_id: int, data_dir: Path) -> dict:
    """A session with its plan, trials, responses and where it is (the UI's one read)."""
    sess = clinic.session(session_id)
    plan = plan_from_json(sess.plan)
    trials = clinic.trials(session_id)
    responses = clinic.responses(session_id)
    prog = progress(plan, trials, responses)
    now = time.time()
    running = next((t for t in trials if t.status == "running"), None)
    cur = plan.steps[prog["current"]] if prog["current"] is not None else None
    timer = None
    if running is not None:
        st = plan.steps[running.step_index]
        elapsed = now - running.started_at
        timer = {"trial_id": running.id, "elapsed_s": elapsed, "min_duration_s": st.min_duration_s,
                 "remaining_s": max(0.0, st.min_duration_s - elapsed)}
    rec_status = read_status(data_dir)
    return {"session": sess.model_dump(), "subject": clinic.subject(sess.subject_id).model_dump(),
            "progress": prog, "current_step": cur.model_dump() if cur else None,
            "next_step": plan.steps[prog["next"]].model_dump() if prog["next"] is not None else None,
            "timer": timer, "mode_labels": MODE_LABELS,
            "trials": [t.model_dump(exclude={"config"}) for t in trials],
            "responses": [r.model_dump() for r in responses],
            "recorder": None if rec_status is None else {**rec_status, "age_s": now - rec_status.get("at", 0)}}


@router.get("/api/sessions/{session_id}", summary="a session: plan, progress, timer, trials, responses")
def get_session(session_id: int, user: ViewerDep, clinic: ClinicDep, data_dir: DataDirDep) -> dict:
    state = session_state(clinic, session_id, data_dir)
    return {**state, "session": withheld(user.role, state["session"]), "subject": withheld(user.role, state["subject"])}


class CloseIn(BaseModel):
    """Why a session ends before every step is done (required then; e.g. "the patient is tired"), and
    whether the controller returns to the mode the session started with (else the last one stays)."""

    model_config = ConfigDict(extra="forbid")
    reason: str = Field(default="", max_length=500)
    return_to_start_mode: bool = Field(
        default=False, description="switch back to the impedance model and HuMRAC state of the session's start")


@router.post("/api/sessions/{session_id}/close", summary="close a session (no more trials or answers); "
             "early, with a reason, while steps are left")
def close_session(session_id: int, user: TherapistDep, clinic: ClinicDep, ctl: ControllerDep, store: StoreDep,
                  lock: CommandLockDep, body: CloseIn | None = None) -> Session:
    if (running := clinic.running_trial()) is not None and running.session_id == session_id:
        raise HTTPException(status.HTTP_409_CONFLICT, "a trial of this session is running: stop it first")
    sess = clinic.session(session_id)
    prog = progress(plan_from_json(sess.plan), clinic.trials(session_id), clinic.responses(session_id))
    left = [s.index + 1 for s in plan_from_json(sess.plan).steps if s.index not in prog["done"]]
    reason = (body.reason if body else "").strip()
    if left and sess.closed_at is None and not reason:
        raise reason_missing(f"steps {', '.join(map(str, left))} are not done: give the reason for ending the "
                             "session early (e.g. the patient is tired)")
    if body is not None and body.return_to_start_mode and sess.closed_at is None:
        if sess.start_impedance is None:
            raise HTTPException(status.HTTP_409_CONFLICT, "the mode this session started with was not recorded "
                                "(the controller had not started): close without returning, then set the mode")
        with lock:
            switch_mode(ctl, store, user, sess.start_impedance, sess.start_humrac,
                        f"session {session_id} closed: back to the mode it started with")
    return clinic.close_session(session_id, user.name, reason, left)


@router.put("/api/sessions/{session_id}/notes", summary="replace a session's notes (audited; also once closed)")
def put_session_notes(session_id: int, body: NotesIn, user: TherapistDep, clinic: ClinicDep) -> Session:
    return clinic.set_session_notes(session_id, body.text, user.name, body.reason)
