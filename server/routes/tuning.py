"""``/api/tuning/jobs``: suggested gains, an in-silico tuning study on a session's subject.

``POST`` starts a job (therapist): the virtual patient scaled to the subject's height and mass walks
the candidates of `controller.tune.run_study` in a child process (`server.tuning_runner`), starting
from the running schedule, in the running mode unless another is asked. One job at a time (409
naming the one that runs). While a trial records on the hardware the start is refused (409) unless
the body confirms it: the search takes CPU the 1 kHz loop needs. A server whose ``tuning_workers``
exceeds the cores minus one refuses every start on the hardware (409 saying so) and warns on the
simulator (the answer's ``warning``). ``GET`` reads jobs (viewers too):
state, progress and, once done, the result (proposal, its changes ranked by effect, predicted
metrics of the start and the proposal on held-out seeds, history). ``GET /api/tuning/minimums``
gives the fewest evaluations per mode that can move the search from its start (the dashboard's
form minimum). ``POST .../cancel`` stops a running job (therapist). Start and
cancel are audited. A job never changes the gains: the therapist reviews the proposal and applies it
through ``PUT /api/gains`` with ``tuning_job`` (see `server.routes.gains`).
"""

from __future__ import annotations

import contextlib
import sqlite3
from typing import Annotated, Any, Literal, get_args

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel, ConfigDict, Field

from controller.errors import ParameterError
from controller.law.params import CONTROL_MODES
from controller.paths import tuning_storage
from controller.tune.space import MIN_GENERATIONS, minimum_evaluations
from sessions.models import Trial
from sessions.tuning import TuningJob, TuningJobs

from ..deps import (
    ClinicDep,
    ControllerDep,
    DataDirDep,
    SettingsDep,
    StoreDep,
    TherapistDep,
    TuningJobsDep,
    TuningRunnerDep,
    ViewerDep,
)
from ..tuning_runner import TuningRunner, default_workers
from .commands import applied_config, refused_422, warn

router = APIRouter(prefix="/api/tuning", tags=["tuning"])

Mode = Literal["neurimp", "viscimp", "neurimp+humrac", "viscimp+humrac"]
#: The virtual patient's anthropometric range (`PatientOptions`; spelled out so the server does not import MuJoCo).
HEIGHT_RANGE_M = (1.4, 2.1)
MASS_RANGE_KG = (40.0, 150.0)
#: Simulated walking one job may ask for (candidates x tuning walks x their seconds, plus the re-scoring), s: about
#: 8 jobs of the defaults (200 x 2 x 30 s + 2 x 3 x 60 s); 5,000 x 20 x 300 s would take days.
MAX_WALKING_S = 100_000.0


class TuningStart(BaseModel):
    """A suggested-gains job on a session's subject; the defaults are the dashboard's."""

    model_config = ConfigDict(extra="forbid")
    session_id: int = Field(ge=1, le=2**62, description="the session whose subject is tuned for")
    mode: Mode | None = Field(default=None, description="control mode to tune; default: the running one")
    evaluations: int = Field(default=200, ge=2, le=5000, description="candidates scored")
    seeds: int | None = Field(default=None, ge=1, le=20, description="tuning seeds per candidate (default: the "
                                                                         "server's ``tuning_seeds``)")
    heldout_seeds: int | None = Field(default=None, ge=1, le=20, description="seeds start and proposal are "
                                                                             "re-scored on (``tuning_heldout_seeds``)")
    seconds: float | None = Field(default=None, ge=2, le=300, description="walking time of a tuning walk, s "
                                                                          "(``tuning_seconds``)")
    heldout_seconds: float | None = Field(default=None, ge=2, le=300,
                                          description="walking time of a held-out walk, s (``tuning_heldout_seconds``)")
    confirm_during_trial: bool = Field(default=False, description="start although a trial records on the "
                                                                  "hardware (the search competes for the CPU)")


class TuningJobPublic(BaseModel):
    """A job: state (running, done, cancelled, failed, interrupted), progress, and the result once ended."""

    id: int
    session_id: int
    subject_id: int
    mode: str
    state: str
    phase: str = Field(description="starting, searching, held-out (re-scoring), cancelling, or the end state")
    done: int = Field(description="candidates scored so far")
    total: int
    best_cost: float | None
    created_at: float
    created_by: str
    ended_at: float | None
    updated_at: float | None
    cancel_by: str | None
    error: str
    options: dict[str, Any]
    result: dict[str, Any] | None = Field(description="`controller.tune.run_study`'s result (only in a single "
                                                      "job's read, not in the list)")
    uses: list[dict[str, Any]] = Field(default_factory=list, description="gain changes made from the proposal: "
                                                                         "``{at, user_name, schedule_version}``")
    warning: str = Field(default="", description="in a start's answer: why this job may disturb the control loop "
                                                 "(too many evaluation processes for this machine)")


def _public(job: TuningJob, tuning: TuningJobs | None = None) -> TuningJobPublic:
    """The job; with ``tuning`` (a single job's read) its result and uses too."""
    public = TuningJobPublic.model_validate(job, from_attributes=True)
    if tuning is None:
        return public.model_copy(update={"result": None})
    uses = [{"at": u.at, "user_name": u.user_name, "schedule_version": u.schedule_version}
            for u in tuning.uses_of(job.id)]
    return public.model_copy(update={"uses": uses})


def trial_refusal(plant: str, running: Trial | None, confirmed: bool) -> str | None:
    """Why a job may not start now, or None: a trial recording on the hardware, unless confirmed."""
    if plant != "hardware" or running is None or confirmed:
        return None
    return (f"trial {running.id} is recording on the prosthesis: a tuning search takes the CPU the 1 kHz control "
            "loop needs. Start it after the trial, or confirm to start it anyway")


def workers_refusal(workers: int | None, ray_address: str | None) -> str | None:
    """Why the server's ``tuning_workers`` is too many for this machine, or None: more local evaluation processes
    than the cores minus one leave the 1 kHz loop no core of its own (on 2 cores, 2 workers put 0.1 % of its ticks
    over 1 ms late and stalled it for 130 ms; one was within noise). On the hardware a start is refused; on the
    simulator it runs with this as its ``warning``."""
    limit = default_workers()
    if ray_address or workers is None or workers <= limit:
        return None
    return (f"KNEETUNE_TUNING_WORKERS is {workers}, but this machine may give a tuning job at most {limit} "
            f"evaluation process{'es' if limit > 1 else ''} (its cores minus one, kept for the 1 kHz control loop): "
            f"set it to {limit} or less, or leave it unset, and restart kneetune serve")


def _anthropometrics_problems(height_m: float, mass_kg: float) -> list[dict]:
    out = []
    for field, value, (lo, hi), unit in (("height_m", height_m, HEIGHT_RANGE_M, "m"),
                                         ("mass_kg", mass_kg, MASS_RANGE_KG, "kg")):
        if not lo <= value <= hi:
            out.append({"field": f"subject.{field}", "value": value, "bound": f"{lo} to {hi}",
                        "message": f"the subject's {field.split('_')[0]} ({value:g} {unit}) is outside the virtual "
                                   f"patient's range {lo:g}-{hi:g} {unit}: no suggestion can be computed for them"})
    return out


def _within_budget(options: dict) -> None:
    walking_s = (options["evaluations"] * options["seeds"] * options["seconds"]
                 + 2 * options["heldout_seeds"] * options["heldout_seconds"])
    if walking_s > MAX_WALKING_S:
        message = (f"{options['evaluations']} candidates x {options['seeds']} walks x {options['seconds']:g} s "
                   f"(and the re-scoring) is {walking_s:,.0f} s of simulated walking, more than a job may take "
                   f"({MAX_WALKING_S:,.0f} s, about 8 default jobs): ask fewer candidates, walks or seconds")
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {"message": message, "problems": [
            {"field": "evaluations", "value": options["evaluations"], "bound": f"walking <= {MAX_WALKING_S:g} s",
             "message": message}]})


def _validated(options: dict) -> None:
    from controller.tune import tune_options  # the search's imports stay out of the server until first used

    try:
        tune_options(**options)
    except ParameterError as exc:
        raise refused_422(exc) from None


@router.post("/jobs", status_code=status.HTTP_202_ACCEPTED, summary="start suggesting gains for a session's subject",
             responses={409: {"description": "a job runs, the session is closed, or a hardware trial records"},
                        422: {"description": "invalid options or a subject outside the virtual patient's range"}})
def start_job(body: TuningStart, user: TherapistDep, clinic: ClinicDep, tuning: TuningJobsDep,
              runner: TuningRunnerDep, ctl: ControllerDep, store: StoreDep, settings: SettingsDep,
              data_dir: DataDirDep) -> TuningJobPublic:
    sess = clinic.session(body.session_id)
    if sess.closed_at is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"session {sess.id} is closed: open a new session to tune")
    subj = clinic.subject(sess.subject_id)
    problems = _anthropometrics_problems(subj.height_m, subj.mass_kg)
    if problems:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            {"message": "; ".join(p["message"] for p in problems), "problems": problems})
    runner.reap(tuning)
    running = tuning.running()
    if running is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"tuning job {running.id} is running: wait for it to finish "
                                                      "or cancel it, then start again")
    too_many = workers_refusal(settings.tuning_workers, settings.tuning_ray_address)
    if too_many and settings.plant == "hardware":
        raise HTTPException(status.HTTP_409_CONFLICT, too_many)
    why = trial_refusal(settings.plant, clinic.running_trial(), body.confirm_during_trial)
    if why:
        raise HTTPException(status.HTTP_409_CONFLICT, {"message": why, "confirm": "confirm_during_trial"})
    cfg = applied_config(ctl)
    mode = body.mode or cfg.schedule.impedance + ("+humrac" if cfg.humrac_enabled else "")
    options = {"subject": None, "height_m": subj.height_m, "mass_kg": subj.mass_kg, "mode": mode,
               "evaluations": body.evaluations, "seeds": body.seeds or settings.tuning_seeds,
               "heldout_seeds": body.heldout_seeds or settings.tuning_heldout_seeds,
               "seconds": body.seconds or settings.tuning_seconds,
               "heldout_seconds": body.heldout_seconds or settings.tuning_heldout_seconds,
               "workers": settings.tuning_workers or default_workers(), "ray_address": settings.tuning_ray_address,
               "start": cfg.schedule.model_dump(mode="json"), "storage": tuning_storage(data_dir),
               "study_name": None, "sampler_seed": 0}
    _validated(options)
    _within_budget(options)
    job = runner.add(tuning, sess.id, subj.id, mode, options, user.name)
    try:   # a job that is not audited or has no process must not block the next one
        store.audit(user.name, "tuning.start", None,
                    {"job": job.id, "mode": mode, "evaluations": body.evaluations, "seeds": options["seeds"],
                     "heldout_seeds": options["heldout_seeds"], "seconds": options["seconds"],
                     "heldout_seconds": options["heldout_seconds"],
                     "start_version": cfg.schedule.version, "during_trial": body.confirm_during_trial},
                    applied=True, detail=f"session {sess.id} tuning job {job.id}")
        runner.start(store, job.id, job.options)
        if too_many:
            warn(f"tuning job {job.id} started on the simulator although {too_many}")
    except BaseException as exc:
        runner.disown(job.id)
        with contextlib.suppress(sqlite3.Error):
            tuning.finish(job.id, "failed", error=f"the job could not start: {exc}")
        raise
    return _public(tuning.job(job.id), tuning).model_copy(update={"warning": too_many or ""})


def _reap(runner: TuningRunner, tuning: TuningJobs) -> None:
    """A read shows a dead job as failed; on a full disk it shows the row as it is (the watcher retries)."""
    with contextlib.suppress(sqlite3.Error):
        runner.reap(tuning)


class Minimums(BaseModel):
    """The fewest evaluations per mode that give CMA-ES its first generations after the start."""

    generations: int = Field(description="CMA-ES generations after the start that number buys")
    evaluations: dict[str, int] = Field(description="mode -> evaluations (the start included)")


@router.get("/minimums", summary="the fewest evaluations per mode that can find a proposal")
def minimums(_: ViewerDep) -> Minimums:
    return Minimums(generations=MIN_GENERATIONS,
                    evaluations={m: minimum_evaluations(CONTROL_MODES[m][0]) for m in get_args(Mode)})


@router.get("/jobs", summary="suggested-gains jobs, newest first (without their results)")
def list_jobs(_: ViewerDep, tuning: TuningJobsDep, runner: TuningRunnerDep,
              session_id: Annotated[int | None, Query(ge=1, le=2**62)] = None) -> list[TuningJobPublic]:
    _reap(runner, tuning)
    return [_public(j) for j in tuning.jobs(session_id)]


@router.get("/jobs/{job_id}", summary="a job: state, progress and, once ended, its result")
def get_job(job_id: int, _: ViewerDep, tuning: TuningJobsDep, runner: TuningRunnerDep) -> TuningJobPublic:
    _reap(runner, tuning)
    return _public(tuning.job(job_id), tuning)


@router.post("/jobs/{job_id}/cancel", summary="stop a running job (no proposal)",
             responses={409: {"description": "the job is not running"}})
def cancel_job(job_id: int, user: TherapistDep, tuning: TuningJobsDep, runner: TuningRunnerDep,
               store: StoreDep) -> TuningJobPublic:
    job = tuning.request_cancel(job_id, user.name)
    store.audit(user.name, "tuning.cancel", "running", "cancelled", applied=True,
                detail=f"session {job.session_id} tuning job {job_id}")
    if not runner.cancel(job_id):   # no child of this server runs it (it just ended): nothing to stop
        tuning.finish(job_id, "cancelled")
    return _public(tuning.job(job_id), tuning)
