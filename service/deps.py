"""Request helpers shared by the routers: authentication, ownership, running store calls."""

from __future__ import annotations

import re
from typing import Any, Callable

from fastapi import Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from traceforge.workers.jobs import Job, JobStore
from traceforge.workers.layout import JobPaths

from .settings import ServiceSettings

# Every job id the service makes is a uuid4 in hex; anything else cannot name a job, and is not sent to the
# store (PostgreSQL refuses text with NUL bytes, which would be a 500).
_JOB_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")

_bearer = HTTPBearer(auto_error=False, description="an API token from `traceforge token create` or "
                                                    "TRACEFORGE_API_TOKENS")


def current_owner(request: Request, cred: HTTPAuthorizationCredentials | None = Depends(_bearer)) -> str:
    """The owner of the request's bearer token; 401 without a valid one."""
    challenge = {"WWW-Authenticate": "Bearer"}
    if cred is None:
        raise HTTPException(401, "missing 'Authorization: Bearer <token>' header", headers=challenge)
    owner = request.app.state.auth.owner(cred.credentials)
    if owner is None:
        raise HTTPException(401, "invalid or revoked API token", headers=challenge)
    return owner


def store_of(request: Request) -> JobStore:
    return request.app.state.store


def settings_of(request: Request) -> ServiceSettings:
    return request.app.state.settings


def owned_job(request: Request, job_id: str, owner: str) -> Job:
    """The job if it exists and belongs to ``owner``; otherwise 404 (the same answer either way,
    so one owner cannot probe for another's job ids)."""
    job = store_of(request).get_job(job_id) if _JOB_ID_RE.fullmatch(job_id) else None
    if job is None or job.owner != owner:
        raise HTTPException(404, f"no job {job_id!r}")
    return job


def job_paths(request: Request, job_id: str) -> JobPaths:
    return JobPaths(settings_of(request).data_dir, job_id)


def files_of(request: Request):
    """Where jobs' inputs and results live: :class:`traceforge.workers.storage.LocalStorage` (the data
    folder) or, with ``--store``, :class:`traceforge.workers.objstore.ObjectStorage`."""
    return request.app.state.files


def remove_job_files(request: Request, job_id: str) -> None:
    files_of(request).remove_job(job_id)


async def in_thread(fn: Callable[..., Any], *args: Any) -> Any:
    """Store calls may wait on a lock; keep them off the event loop."""
    return await run_in_threadpool(fn, *args)
