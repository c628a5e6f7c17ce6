"""Trials: start and stop a walk of the protocol (mode switch, trial markers), exports per trial.

Starting a trial switches the controller to the step's control mode (audited as the dashboard's
mode changes are), stores the trial with the configuration snapshot that runs, then sends
``trial_start`` with the trial's id: from that tick on the controller tags every record and
the recorder process writes them. Stopping sends ``trial_stop``, waits briefly for the
recorder's end marker and records safety flags seen in the recording. A trial shorter than its
step's minimum, or one that saw an e-stop, leaves the step due unless the therapist accepts it
(``accept`` on the stop, or ``POST /api/trials/{id}/accept`` afterwards).

Controller and store agree in every failure order: the store says ``running`` before the
controller tags a record, and a trial the controller did not confirm is stopped there and
marked aborted. If the store cannot be written (a full disk) the answer is 503 and the same
request can be sent again: a stop whose trial the controller no longer runs only marks the store.
No trial starts while the data disk is below ``trial_min_bytes`` (507), nor on the hardware while a
suggested-gains job runs unless the therapist confirms it (409 with ``confirm``; the audit entry names
the job).
"""

from __future__ import annotations

import contextlib
import sqlite3
import time
from pathlib import Path

import numpy as np
from fastapi import APIRouter, HTTPException, status
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field

from controller.runtime.ipc import Flag, Reply
from sessions.clinic import Clinic
from sessions.export import trial_c3d, trial_csv
from sessions.models import Trial
from sessions.protocol import MODES, Plan, Step, plan_from_json, progress
from sessions.recorder import read_status, trial_complete
from sessions.recording import Recording, RecordingError, controller_stalls, read_recording
from sessions.report_events import fall_starts_s

from ..deps import (
    ClinicDep,
    CommandLockDep,
    ControllerDep,
    ControllerLink,
    DataDirDep,
    SettingsDep,
    StoreDep,
    TherapistDep,
    TuningJobsDep,
    ViewerDep,
)
from ..disk import too_full_for_a_trial
from .commands import REPLY_TIMEOUT_S, applied_config, switch_mode, warn

router = APIRouter(tags=["trials"])

#: How long a stop waits for the recorder's end marker, s.
RECORDER_WAIT_S = 2.0


class TrialStart(BaseModel):
    """Which walk of the plan to start (the due one, or an earlier one to walk again)."""

    model_config = ConfigDict(extra="forbid")
    step_index: int = Field(ge=0, le=1000)
    confirm_tuning_job: bool = Field(default=False, description="start on the hardware although a suggested-gains "
                                                                "job runs (the search competes for the CPU)")


def tuning_refusal(plant: str, job_id: int | None, confirmed: bool) -> str | None:
    """Why a trial may not start now, or None: a tuning job running beside a hardware trial, unless confirmed."""
    if plant != "hardware" or job_id is None or confirmed:
        return None
    return (f"tuning job {job_id} is running: its search takes CPU the 1 kHz control loop needs while the patient "
            "walks. Cancel the job (Suggested gains), or confirm to start the trial anyway")


class TrialStop(BaseModel):
    """Stop the running trial; ``abort`` marks it not to be analysed; ``accept`` counts it as the step's
    walk although it was short or saw an e-stop."""

    model_config = ConfigDict(extra="forbid")
    abort: bool = False
    accept: bool = False
    reason: str = Field(default="", max_length=500)


class TrialAccept(BaseModel):
    """Why a short trial, or one with an e-stop, counts as its step's walk."""

    model_config = ConfigDict(extra="forbid")
    reason: str = Field(default="", max_length=500)


class TrialPublic(BaseModel):
    """A trial and the state of its recording.

    ``lost`` counts samples the controller made that are not in the file, ``lost_by_reason``
    splits them (``ring``, ``disk``, ``unexplained``); ``missed_deadlines`` counts ticks the
    controller skipped (no sample exists for them, so they are not lost).
    """

    trial: Trial
    recording_complete: bool
    samples: int | None
    torn_tail_bytes: int | None
    lost: int | None
    lost_by_reason: dict[str, int] | None = None
    missed_deadlines: int | None = None


def _due_walk(clinic: Clinic, session_id: int, step_index: int) -> tuple[Plan, Step]:
    """(plan, step) of an open session whose walking step ``step_index`` may start now; 409 or 422 otherwise."""
    sess = clinic.session(session_id)
    if sess.closed_at is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} is closed")
    plan = plan_from_json(sess.plan)
    if step_index >= len(plan.steps) or plan.steps[step_index].kind != "walk":
        walks = [s.index for s in plan.steps if s.kind == "walk"]
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": "not a walking step, nothing started",
            "problems": [{"field": "step_index", "value": step_index, "bound": f"one of {walks}",
                          "message": "step_index must name a walking step of the plan"}]})
    step = plan.steps[step_index]
    prog = progress(plan, clinic.trials(session_id), clinic.responses(session_id))
    if prog["current"] is not None and step.index > prog["current"]:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            f"step {step.index + 1} is not due: step {prog['current'] + 1} comes first")
    return plan, step


@router.post("/api/sessions/{session_id}/trials", status_code=status.HTTP_201_CREATED,
             summary="start the walk of a plan step",
             responses={409: {"description": "not now"}, 507: {"description": "the data disk is too full"}})
def start_trial(session_id: int, body: TrialStart, user: TherapistDep, clinic: ClinicDep, ctl: ControllerDep,
                store: StoreDep, lock: CommandLockDep, settings: SettingsDep, tuning: TuningJobsDep) -> Trial:
    plan, step = _due_walk(clinic, session_id, body.step_index)
    running = clinic.running_trial()
    if running is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"trial {running.id} is running: stop it first")
    job = tuning.running()
    why = tuning_refusal(settings.plant, None if job is None else job.id, body.confirm_tuning_job)
    if why:
        raise HTTPException(status.HTTP_409_CONFLICT, {"message": why, "confirm": "confirm_tuning_job"})
    full = too_full_for_a_trial(settings.data_dir, settings.trial_min_bytes)
    if full:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, full)
    assert step.mode is not None   # a walking step names its mode (make_plan)
    imp, humrac = MODES[step.mode]
    reason = f"session {session_id} step {step.index + 1}: {step.mode}"
    with lock:
        if (ctl.config() or {}).get("estop"):
            raise HTTPException(status.HTTP_409_CONFLICT, "the e-stop is latched: make the patient safe, reset "
                                "the e-stop (at the top of the page), then start the trial")
        switch_mode(ctl, store, user, imp, humrac, reason)
        cfg = applied_config(ctl)
        trial = clinic.add_trial(session_id, step.index, step.condition, step.slot, step.mode, imp, humrac,
                                 plan.protocol.speed_m_s, cfg.model_dump(mode="json"), user.name,
                                 beside_tuning_job=None if job is None or settings.plant != "hardware" else job.id)
        try:
            reply = ctl.send({"op": "trial_start", "trial_id": trial.id,
                              "label": f"session {session_id} {step.condition}/{step.slot} {step.mode}"},
                             REPLY_TIMEOUT_S)
        except TimeoutError as exc:
            reply = Reply(False, str(exc), {"unconfirmed": True})
        if not reply.accepted:
            if (reply.detail or {}).get("unconfirmed"):   # it may start late: make sure it does not run
                with contextlib.suppress(TimeoutError):
                    ctl.send({"op": "trial_stop", "trial_id": trial.id}, REPLY_TIMEOUT_S)
            clinic.end_trial(trial.id, "aborted", user.name, reason=f"the controller refused: {reply.reason}")
            raise HTTPException(status.HTTP_409_CONFLICT, f"the controller refused to start the trial: {reply.reason}")
    return clinic.trial(trial.id)


@router.post("/api/trials/{trial_id}/stop", summary="stop the running trial")
def stop_trial(trial_id: int, body: TrialStop, user: TherapistDep, clinic: ClinicDep, ctl: ControllerDep,
               lock: CommandLockDep, data_dir: DataDirDep, settings: SettingsDep) -> TrialPublic:
    t = clinic.trial(trial_id)
    if t.status != "running":
        raise HTTPException(status.HTTP_409_CONFLICT, f"trial {trial_id} is not running (it is {t.status})")
    with lock:
        try:
            reply = ctl.send({"op": "trial_stop", "trial_id": trial_id}, REPLY_TIMEOUT_S)
        except TimeoutError as exc:
            reply = Reply(False, str(exc), {})
    # A refused stop: the controller still tags records (or is gone); keep the trial open unless told to abort.
    if not reply.accepted and "no trial is running" not in reply.reason and not body.abort:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            f"the controller refused to stop the trial: {reply.reason}; stop with abort")
    try:
        t = clinic.end_trial(trial_id, "aborted" if body.abort else "done", user.name, reason=body.reason)
    except sqlite3.Error as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE,
                            f"the controller stopped trial {trial_id}, but the store could not mark it ({exc}): "
                            "free space on the data disk, then press stop again") from None
    status_ = read_status(data_dir)
    recorder_alive = status_ is not None and time.time() - status_.get("at", 0) < 3.0
    end = time.monotonic() + (RECORDER_WAIT_S if recorder_alive else 0.0)
    while time.monotonic() < end and not trial_complete(data_dir, trial_id):
        time.sleep(0.02)
    try:
        _note_safety(clinic, t, data_dir, ctl, reply, settings.stall_threshold_s)
    except sqlite3.Error as exc:   # the trial is stopped and stored; only its notes could not be
        warn(f"trial {trial_id}: safety events not stored ({exc})")
    if body.accept and not body.abort:
        clinic.accept_trial(trial_id, user.name, body.reason.strip() or "accepted when stopped")
    return _public(clinic.trial(trial_id), data_dir)


@router.post("/api/trials/{trial_id}/accept", summary="count a short trial, or one with an e-stop, as walked",
             responses={409: {"description": "the trial is not a finished one"}})
def accept_trial(trial_id: int, body: TrialAccept, user: TherapistDep, clinic: ClinicDep,
                 data_dir: DataDirDep) -> TrialPublic:
    return _public(clinic.accept_trial(trial_id, user.name, body.reason.strip() or "accepted by the therapist"),
                   data_dir)


def _note_safety(clinic: Clinic, t: Trial, data_dir: Path, ctl: ControllerLink, reply: Reply,
                 stall_threshold_s: float) -> None:
    """Safety events of a trial: e-stop, safety flags in the recording, controller stalls, recording problems."""
    try:
        doc = ctl.config() or {}
    except Exception:
        doc = {}
    if doc.get("estop"):
        clinic.mark_trial_estop(t.id)
        clinic.add_safety_event(t.session_id, t.id, "estop latched", "the e-stop was latched when the trial stopped")
    if not reply.accepted:
        clinic.add_safety_event(t.session_id, t.id, "controller", f"trial_stop refused: {reply.reason}")
    try:
        rec = read_recording(data_dir / t.recording)
    except (OSError, RecordingError):
        clinic.add_safety_event(t.session_id, t.id, "recording missing",
                                "no recording file: was the recorder running?")
        return
    _note_timed_events(clinic, t, rec.records, stall_threshold_s)
    estop = np.count_nonzero(rec.records["flags"] & Flag.ESTOP)
    if estop:
        clinic.mark_trial_estop(t.id)
        clinic.add_safety_event(t.session_id, t.id, "estop during trial", f"e-stop latched in {estop} ticks")
    flags = rec.records["safety_events"]
    if len(flags) and flags.any():
        bits = int(np.bitwise_or.reduce(flags))
        clinic.add_safety_event(t.session_id, t.id, "safety flags",
                                f"safety flags 0x{bits:x} raised in {int(np.count_nonzero(flags))} ticks")
    if not rec.complete:
        clinic.add_safety_event(t.session_id, t.id, "recording cut", "no end marker: the recorder did not finish")
    if rec.lost_total or rec.torn_tail_bytes:
        why = ", ".join(f"{n} {k}" for k, n in (rec.lost_by_reason or {}).items() if n)
        clinic.add_safety_event(t.session_id, t.id, "recording gap",
                                f"{rec.lost_total} samples lost ({why or 'none'}), torn tail {rec.torn_tail_bytes} B; "
                                f"{rec.missed_deadlines} missed deadlines (no sample) are not counted as lost")


def _note_timed_events(clinic: Clinic, t: Trial, r: np.ndarray, stall_threshold_s: float) -> None:
    """The trial's falls (each at its time) and its controller stalls (the longest's time)."""
    for at_s in fall_starts_s(r):
        clinic.add_safety_event(t.session_id, t.id, "fall", f"the simulated patient fell {at_s:.1f} s into the trial",
                                at=t.started_at + at_s)
    stalls = controller_stalls(r, stall_threshold_s)
    if stalls:
        at_s, longest_s = max(stalls, key=lambda st: st[1])
        clinic.add_safety_event(t.session_id, t.id, "controller stall",
                                f"the 1 kHz loop stalled {len(stalls)} time{'s' if len(stalls) > 1 else ''} for more "
                                f"than {stall_threshold_s * 1e3:g} ms, the longest {longest_s * 1e3:.0f} ms at "
                                f"{at_s:.1f} s into the trial: the knee held its last command meanwhile",
                                at=t.started_at + at_s)


def _public(t: Trial, data_dir: Path) -> TrialPublic:
    try:
        rec = read_recording(data_dir / t.recording)
        return TrialPublic(trial=t, recording_complete=rec.complete, samples=len(rec.records),
                           torn_tail_bytes=rec.torn_tail_bytes, lost=rec.lost_total, lost_by_reason=rec.lost_by_reason,
                           missed_deadlines=rec.missed_deadlines)
    except (OSError, RecordingError):
        return TrialPublic(trial=t, recording_complete=False, samples=None, torn_tail_bytes=None, lost=None)


@router.get("/api/trials/{trial_id}", summary="a trial and its recording's state")
def get_trial(trial_id: int, _: ViewerDep, clinic: ClinicDep, data_dir: DataDirDep) -> TrialPublic:
    return _public(clinic.trial(trial_id), data_dir)


def _records_of(clinic: Clinic, trial_id: int, data_dir: Path) -> tuple[Trial, Recording]:
    t = clinic.trial(trial_id)
    try:
        return t, read_recording(data_dir / t.recording)
    except FileNotFoundError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"trial {trial_id} has no recording") from None
    except RecordingError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"trial {trial_id}: {exc}") from None


@router.get("/api/trials/{trial_id}/export.csv", summary="every sample of a trial as CSV", response_class=Response,
            responses={200: {"description": "the CSV", "content": {"text/csv": {}}}})
def export_csv(trial_id: int, _: TherapistDep, clinic: ClinicDep, data_dir: DataDirDep) -> Response:
    t, rec = _records_of(clinic, trial_id, data_dir)
    return Response(trial_csv(rec.records), media_type="text/csv", headers={
        "Content-Disposition": f'attachment; filename="trial-{t.id:06d}.csv"'})


@router.get("/api/trials/{trial_id}/export.c3d", summary="a trial as C3D (analog channels at 1 kHz, events)",
            response_class=Response, responses={200: {"description": "the C3D file",
                                                      "content": {"application/octet-stream": {}}}})
def export_c3d(trial_id: int, _: TherapistDep, clinic: ClinicDep, data_dir: DataDirDep) -> Response:
    t, rec = _records_of(clinic, trial_id, data_dir)
    side = clinic.subject(clinic.session(t.session_id).subject_id).prosthetic_side
    try:
        data = trial_c3d(rec.records, side, f"trial {t.id} {t.control_mode}")
    except ValueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"trial {trial_id} cannot be a C3D file: {exc}") from None
    return Response(data, media_type="application/octet-stream", headers={
        "Content-Disposition": f'attachment; filename="trial-{t.id:06d}.c3d"'})
