"""``/api/jobs``: background jobs (fine-tuning, evaluation): poll status, progress and the log."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.responses import PlainTextResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.lab.api.deps import LabRoute, get_session
from server.lab.api.schemas import JobOut
from server.lab.api.validation import IdPath, IdQuery
from server.lab.auth import require_staff
from server.lab.db import Job, JobKind, JobStatus, fetch

router = APIRouter(
    prefix="/api/jobs", tags=["jobs"], dependencies=[Depends(require_staff)], route_class=LabRoute
)
SessionDep = Annotated[Session, Depends(get_session)]
MAX_LOG_BYTES = 256 * 1024


@router.get("", summary="List jobs, newest first", response_model=list[JobOut])
def list_jobs(
    session: SessionDep,
    kind: JobKind | None = None,
    status: JobStatus | None = None,
    round_id: IdQuery = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> list[Job]:
    query = select(Job)
    if kind is not None:
        query = query.where(Job.kind == kind)
    if status is not None:
        query = query.where(Job.status == status)
    if round_id is not None:
        query = query.where(Job.round_id == round_id)
    return list(session.scalars(query.order_by(Job.id.desc()).limit(limit)))


@router.get(
    "/{job_id}", summary="One job: status, progress in [0, 1], message, result", response_model=JobOut
)
def get_job(job_id: IdPath, session: SessionDep) -> Job:
    return fetch(session, Job, job_id, "job")


@router.get(
    "/{job_id}/log",
    summary="The tail of the job's log (last 256 KiB)",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/plain": {}}}},
)
def get_job_log(job_id: IdPath, session: SessionDep) -> PlainTextResponse:
    job = fetch(session, Job, job_id, "job")
    try:
        with open(job.log_path, "rb") as file:
            file.seek(0, 2)
            size = file.tell()
            file.seek(max(0, size - MAX_LOG_BYTES))
            text = file.read().decode("utf-8", errors="replace")
    except FileNotFoundError:
        text = ""
    return PlainTextResponse(text)
