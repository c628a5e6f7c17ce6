"""``/api/gains``: the four-state gain schedule (Table I) the controller runs, and changes to it.

``GET`` returns the schedule with its ``version`` (also as the ``ETag``). ``PUT`` needs
``If-Match: <version>``: a stale version is 409, a missing one 428; an invalid schedule is
422 naming each field, value and bound, and then nothing is sent. Fields left out of the
body keep their running values, so ``{"schedule": {"state1": {"K": 4}}}`` changes one gain.
New gains take effect at the next entry into their state (`controller.law`). A change made from a
suggested-gains proposal names its job (``tuning_job``): a finished job with a proposal, of a session that
is open (and that of the trial recording, if one records), for the mode the change runs; otherwise 422
and nothing is sent. The use is recorded with the audit entry, the version it produced and each field
set otherwise than proposed (`sessions.tuning`).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Header, HTTPException, Response, status
from pydantic import BaseModel, ConfigDict, Field

from controller.errors import ParameterError
from controller.law.params import ControllerConfig, GainSchedule, StateGains, field_bounds, merge_schedule, parse
from sessions.clinic import Clinic, NotFound
from sessions.tuning import TuningJob, TuningJobs, proposal_differences

from ..deps import (
    ClinicDep,
    CommandLockDep,
    ControllerDep,
    SettingsDep,
    StoreDep,
    TherapistDep,
    TuningJobsDep,
    ViewerDep,
)
from .commands import applied_config, jsonable, plain_message, refused_422, require_reason, send_and_audit

router = APIRouter(prefix="/api/gains", tags=["gains"])

STATES = ("state1", "state2", "state3", "state4")


class GainsPublic(BaseModel):
    """The running schedule."""

    version: int
    schedule: dict[str, Any] = Field(description="a GainSchedule as JSON")


class GainsUpdate(BaseModel):
    """A change to the schedule: any subset of states and fields, and why."""

    model_config = ConfigDict(extra="forbid")
    schedule: dict[str, Any] = Field(description="GainSchedule fields to change; others keep their values")
    reason: str = Field(default="", max_length=500, description="why (kept in the audit log); required")
    tuning_job: int | None = Field(default=None, ge=1, le=2**62,
                                   description="the finished suggested-gains job (`/api/tuning/jobs`) this change "
                                               "comes from; the session report lists it")


class FieldMeta(BaseModel):
    """One per-state parameter as the tuning table shows it."""

    name: str
    label: str
    unit: str
    min: float | None
    max: float | None
    description: str


class GainsMeta(BaseModel):
    """What the tuning table needs besides the values: states, fields, units, bounds, defaults."""

    states: dict[str, str]
    fields: list[FieldMeta]
    defaults: dict[str, Any]
    confirm_factor: float = Field(description="a change by more than this factor (or its inverse), or to a bound, "
                                              "needs an explicit confirmation in the dashboard")


def _field_meta() -> list[FieldMeta]:
    out = []
    for name, info in StateGains.model_fields.items():
        lo, hi = field_bounds(StateGains, name)
        parts = [p.strip() for p in (info.description or "").split(",")]
        out.append(FieldMeta(name=name, label=parts[0], unit=parts[1] if len(parts) > 1 else "",
                             min=lo, max=hi, description=info.description or ""))
    return out


_META = GainsMeta(
    states={s: GainSchedule.model_fields[s].description or s for s in STATES},
    fields=_field_meta(),
    defaults=GainSchedule().model_dump(mode="json"),
    confirm_factor=2.0,
)


_UNITS = {f.name: f.unit for f in _META.fields}


def _words(problem: dict[str, Any]) -> str | None:
    """A refused field of the schedule in the therapist's words ("k_i in state 3 must be at most 10 Nm/deg ...")."""
    state, _, name = str(problem.get("field", "")).partition(".")
    if state not in STATES or name not in _UNITS:
        return None
    return plain_message(f"{name} in state {state[-1]}", problem.get("bound"), problem.get("value"), _UNITS[name])


def _public(schedule: GainSchedule, response: Response) -> GainsPublic:
    response.headers["ETag"] = f'"{schedule.version}"'
    return GainsPublic(version=schedule.version, schedule=schedule.model_dump(mode="json"))


def _version_of(if_match: str) -> int | None:
    tag = if_match.strip().removeprefix("W/").strip('"')
    return int(tag) if tag.isascii() and tag.isdigit() and len(tag) < 19 else None  # "²".isdigit() is True


def _tuning_refusal(job: TuningJob, clinic: Clinic, mode: str) -> str | None:
    """Why a change may not name ``job``, or None: only a finished proposal of an open session, for the mode the
    change runs, and (while a trial records) of the trial's session."""
    if job.state != "done" or not job.proposal:
        return f"tuning job {job.id} is {job.state}" + ("" if job.state != "done" else " without a proposal")
    if clinic.session(job.session_id).closed_at is not None:
        return f"tuning job {job.id} belongs to session {job.session_id}, which is closed"
    trial = clinic.running_trial()
    if trial is not None and trial.session_id != job.session_id:
        return f"tuning job {job.id} belongs to session {job.session_id}, but trial {trial.id} of session " \
               f"{trial.session_id} is recording"
    if job.mode != mode:
        return f"tuning job {job.id} tuned {job.mode}, but this change runs {mode}"
    return None


def _check_tuning_job(tuning: TuningJobs, clinic: Clinic, job_id: int | None, mode: str) -> TuningJob | None:
    """The job a change names (None if it names none); 422 unless `_tuning_refusal` admits it."""
    if job_id is None:
        return None
    try:
        job = tuning.job(job_id)
        why = _tuning_refusal(job, clinic, mode)
    except NotFound:
        job, why = None, f"there is no tuning job {job_id}"
    if why:
        message = f"{why}: a change can name only a finished proposal of an open session for the running mode; " \
                  "nothing was applied"
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": message, "problems": [{"field": "tuning_job", "value": job_id, "bound": "a finished job",
                                              "message": message}]})
    return job


@router.get("", summary="the running gain schedule and its version")
def get_gains(_: ViewerDep, ctl: ControllerDep, response: Response) -> GainsPublic:
    return _public(applied_config(ctl).schedule, response)


@router.get("/meta", summary="states, fields, units, bounds and Table I defaults")
def get_gains_meta(_: ViewerDep, settings: SettingsDep) -> GainsMeta:
    return _META.model_copy(update={"confirm_factor": settings.gain_confirm_factor})


@router.put("", summary="change the schedule (If-Match: the version it was based on)",
            responses={409: {"description": "stale version or refused by the controller"},
                       422: {"description": "invalid: each field, value and bound; nothing applied"},
                       428: {"description": "If-Match missing"}})
def put_gains(body: GainsUpdate, user: TherapistDep, ctl: ControllerDep, store: StoreDep,
              lock: CommandLockDep, clinic: ClinicDep, tuning: TuningJobsDep, response: Response,
              if_match: Annotated[str | None, Header()] = None) -> GainsPublic:
    if if_match is None:
        raise HTTPException(status.HTTP_428_PRECONDITION_REQUIRED,
                            "send If-Match with the version you edited (from GET /api/gains)")
    based_on = _version_of(if_match)
    if based_on is None:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            {"message": "If-Match must be a schedule version number",
                             "problems": [{"field": "If-Match", "value": jsonable(if_match[:40]),
                                           "bound": "integer >= 0", "message": "not a version"}]})
    reason = require_reason(body.reason, "gain change")
    with lock:
        config = applied_config(ctl)
        current = config.schedule
        if based_on != current.version:
            raise HTTPException(status.HTTP_409_CONFLICT,
                                {"message": f"the schedule changed meanwhile (you edited version {based_on}, "
                                            f"version {current.version} runs): reload and apply again",
                                 "version": current.version})
        try:
            new = parse(GainSchedule, merge_schedule(current, body.schedule, current.version + 1))
            parse(ControllerConfig, {**config.model_dump(mode="json"), "schedule": new.model_dump(mode="json")})
        except ParameterError as exc:
            raise refused_422(exc, _words) from None
        job = _check_tuning_job(tuning, clinic, body.tuning_job,
                                new.impedance + ("+humrac" if config.humrac_enabled else ""))
        differs = None if job is None else proposal_differences(job.proposal or {}, current.model_dump(mode="json"),
                                                                new.model_dump(mode="json"))
        send_and_audit(ctl, store, user, {"op": "set_schedule", "schedule": new.model_dump(mode="json")},
                       action="gains", old=current.model_dump(mode="json"), new=new.model_dump(mode="json"),
                       reason=reason, on_applied=None if job is None else
                       lambda entry_id: tuning.add_use(job.id, entry_id, user.name, new.version, differs))
        clinic.mark_running_trial(gain_change=True)
    return _public(new, response)
