"""Reports (HTML and PDF) and the de-identified archive, each built in the background with progress.

Builds run one at a time in a child process (`server.report_worker`), never in the API process: the
e-stop and the status answer at once whatever is being built.

A report is built in one language (``lang``: ``en`` or ``de``, `sessions.report_text`); the
archive is language-free. Both are jobs of `ReportJobs`: start with a POST (202 and the job),
poll the job, then download.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.responses import HTMLResponse, Response
from pydantic import BaseModel, ConfigDict

from sessions.analysis import AnalysisOptions
from sessions.store import Store

from .. import report_worker
from ..deps import ClinicDep, DataDirDep, StoreDep, TherapistDep
from ..report_worker import ReportWorker

router = APIRouter(tags=["reports"])


Lang = Literal["en", "de"]
LANG_NAMES = {"en": "English", "de": "German"}
#: How long ``GET /api/sessions/{id}/archive.zip`` waits for its build, s.
WAIT_ARCHIVE_S = 120.0


@dataclass
class Job:
    """One report or archive being built."""

    id: str
    session_id: int
    kind: Literal["report", "archive"] = "report"
    lang: str = "en"
    state: Literal["running", "done", "failed"] = "running"
    progress: float = 0.0
    what: str = "queued"
    error: str = ""
    html: str = ""
    pdf: bytes = b""
    zip: bytes = b""
    created: float = field(default_factory=time.time)
    took_s: float | None = None
    ended: threading.Event = field(default_factory=threading.Event, repr=False)


class ReportJobs:
    """The report and archive jobs of one server process (the newest 20 kept), built by one `ReportWorker`."""

    KEEP = 20

    def __init__(self, worker: ReportWorker | None = None) -> None:
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self.worker = worker or ReportWorker()

    def start(self, store: Store, session_id: int, data_dir: str | Path, options: AnalysisOptions | None = None,
              lang: str = "en", kind: Literal["report", "archive"] = "report") -> Job:
        """Queue the build for the build process (`server.report_worker`); returns the job at once."""
        job = Job(secrets.token_hex(8), session_id, kind=kind, lang=lang)
        with self._lock:
            self._jobs[job.id] = job
            for old in sorted(self._jobs.values(), key=lambda j: j.created)[:-self.KEEP]:
                del self._jobs[old.id]
        t0 = time.perf_counter()

        def report(what: str, *args: Any) -> None:
            if what == "progress":
                job.progress, job.what = args
                return
            if what == "done":
                for part, data in args[0].items():
                    setattr(job, part, data)
                job.progress, job.what, job.state = 1.0, "done", "done"
            else:
                job.state, job.error = "failed", args[0]
            job.took_s = time.perf_counter() - t0
            job.ended.set()

        ahead = self.worker.submit(report_worker.request(kind, store.path, session_id, data_dir, options, lang), report)
        if ahead:
            job.what = f"queued behind {ahead} other build{'s' if ahead > 1 else ''}"
        return job

    def get(self, job_id: str, kind: str = "report") -> Job:
        """The job (404 if unknown, dropped, or of another kind)."""
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None or job.kind != kind:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no {kind} job {job_id}: build the {kind} again")
        return job


def get_jobs(request: Request) -> ReportJobs:
    """The app's report jobs."""
    return request.app.state.report_jobs


JobsDep = Annotated[ReportJobs, Depends(get_jobs)]


class ReportRequest(BaseModel):
    """Analysis choices of a report (`sessions.analysis.AnalysisOptions`)."""

    model_config = ConfigDict(extra="forbid")
    reference: Literal["recorded", "normative"] = "recorded"


class JobPublic(BaseModel):
    """A report job's state; ``progress`` 0..1."""

    id: str
    session_id: int
    kind: str
    lang: str
    state: str
    progress: float
    what: str
    error: str
    took_s: float | None


def _public(j: Job) -> JobPublic:
    return JobPublic(id=j.id, session_id=j.session_id, kind=j.kind, lang=j.lang, state=j.state,
                     progress=round(j.progress, 3), what=j.what,
                     error=j.error, took_s=j.took_s)


@router.post("/api/sessions/{session_id}/report", status_code=status.HTTP_202_ACCEPTED,
             summary="build the session report (poll the job for progress)")
def start_report(session_id: int, user: TherapistDep, clinic: ClinicDep, store: StoreDep, jobs: JobsDep,
                 data_dir: DataDirDep, body: ReportRequest | None = None,
                 lang: Annotated[Lang, Query(description="language of the report: en or de")] = "en") -> JobPublic:
    clinic.session(session_id)
    opts = AnalysisOptions(reference=(body or ReportRequest()).reference)
    store.audit(user.name, "report.build", None, {"reference": opts.reference, "lang": lang}, applied=True,
                detail=f"session {session_id}")
    return _public(jobs.start(store, session_id, data_dir, opts, lang))


@router.get("/api/reports/{job_id}", summary="progress of a report job")
def get_report_job(job_id: str, _: TherapistDep, jobs: JobsDep) -> JobPublic:
    return _public(jobs.get(job_id))


def _done(jobs: ReportJobs, job_id: str, kind: str = "report", lang: str | None = None) -> Job:
    j = jobs.get(job_id, kind)
    if j.state != "done":
        raise HTTPException(status.HTTP_409_CONFLICT, f"the {kind} is {j.state}" + (f": {j.error}" if j.error else ""))
    if lang is not None and lang != j.lang:
        raise HTTPException(status.HTTP_409_CONFLICT, f"this report was built in {LANG_NAMES[j.lang]}: build it "
                                                      f"again with lang={lang} for {LANG_NAMES[lang]}")
    return j


LangQuery = Annotated[Lang | None, Query(description="the language the report was built in (checked if given)")]


@router.get("/api/reports/{job_id}/report.html", response_class=HTMLResponse, summary="the report, HTML")
def report_html(job_id: str, _: TherapistDep, jobs: JobsDep, lang: LangQuery = None) -> HTMLResponse:
    j = _done(jobs, job_id, lang=lang)
    return HTMLResponse(j.html, headers={"Content-Disposition": f'inline; filename="session-{j.session_id}.html"'})


@router.get("/api/reports/{job_id}/report.pdf", summary="the report, PDF", response_class=Response,
            responses={200: {"description": "the PDF", "content": {"application/pdf": {}}}})
def report_pdf(job_id: str, _: TherapistDep, jobs: JobsDep, lang: LangQuery = None) -> Response:
    j = _done(jobs, job_id, lang=lang)
    return Response(j.pdf, media_type="application/pdf",
                    headers={"Content-Disposition": f'attachment; filename="session-{j.session_id}.pdf"'})


@router.post("/api/sessions/{session_id}/archive", status_code=status.HTTP_202_ACCEPTED,
             summary="build the de-identified archive (poll the job for progress)")
def start_archive(session_id: int, user: TherapistDep, clinic: ClinicDep, store: StoreDep, jobs: JobsDep,
                  data_dir: DataDirDep) -> JobPublic:
    clinic.session(session_id)
    store.audit(user.name, "export.deidentified", None, None, applied=True, detail=f"session {session_id}")
    return _public(jobs.start(store, session_id, data_dir, kind="archive"))


@router.get("/api/archives/{job_id}", summary="progress of an archive job")
def get_archive_job(job_id: str, _: TherapistDep, jobs: JobsDep) -> JobPublic:
    return _public(jobs.get(job_id, "archive"))


@router.get("/api/archives/{job_id}/archive.zip", summary="the built archive (zip)", response_class=Response,
            responses={200: {"description": "the zip", "content": {"application/zip": {}}}})
def archive_zip(job_id: str, _: TherapistDep, jobs: JobsDep) -> Response:
    j = _done(jobs, job_id, "archive")
    return Response(j.zip, media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="session-{j.session_id}-deidentified.zip"'})


@router.get("/api/sessions/{session_id}/archive.zip", summary="the session, de-identified (zip), built while you wait",
            response_class=Response, responses={200: {"description": "the zip", "content": {"application/zip": {}}}})
def archive(session_id: int, user: TherapistDep, clinic: ClinicDep, store: StoreDep, jobs: JobsDep,
            data_dir: DataDirDep) -> Response:
    clinic.session(session_id)
    job = jobs.start(store, session_id, data_dir, kind="archive")
    if not job.ended.wait(WAIT_ARCHIVE_S):
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"the archive is still being built: fetch it from "
                                                                 f"/api/archives/{job.id} when it is done")
    data = _done(jobs, job.id, "archive").zip
    store.audit(user.name, "export.deidentified", None, None, applied=True, detail=f"session {session_id}")
    return Response(data, media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="session-{session_id}-deidentified.zip"'})
