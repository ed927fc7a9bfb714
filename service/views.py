"""Response bodies of the API (pydantic models, so /openapi.json describes them) and the page token."""

from __future__ import annotations

import base64
import binascii
import json
from datetime import datetime, timezone
from typing import Any, Literal

from pydantic import BaseModel, Field

from traceforge.workers.jobs import RUNNING, Job

Status = Literal["queued", "running", "succeeded", "failed", "canceled"]


class InputOut(BaseModel):
    name: str = Field(description="the stored (sanitised) file name")
    bytes: int


class WorkerOut(BaseModel):
    id: str
    host: str
    pid: int


class JobOut(BaseModel):
    id: str
    status: Status
    progress: float = Field(description="0..1: frames processed / frames in the input; 1 once succeeded")
    stage: str | None = Field(description="queued, starting, processing, archiving, done, retry_wait, failed, canceled")
    attempts: int
    max_attempts: int
    error: str | None = Field(description="why it failed; while a retry is pending, the last attempt's error")
    created_at: str
    started_at: str | None = Field(description="start of the latest attempt")
    finished_at: str | None
    chunks: int
    chunks_3d: int
    chunks_2d: int
    triplets: int = Field(description="training triplets: one per query frame of each chunk")
    triplets_3d: int
    triplets_2d: int
    video_id: str
    input: InputOut
    options: dict[str, Any]
    worker: WorkerOut | None = Field(description="the worker holding the job, while running")
    links: dict[str, str]


class JobList(BaseModel):
    jobs: list[JobOut]
    next_page_token: str | None = Field(description="pass as page_token for the next page; null on the last")


def iso(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, tz=timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def job_out(job: Job) -> JobOut:
    worker = None
    if job.status == RUNNING and job.worker_id:
        worker = WorkerOut(id=job.worker_id, host=job.worker_host or "", pid=int(job.worker_pid or 0))
    base = f"/v1/jobs/{job.id}"
    links = {"self": base}
    if job.status == "succeeded":
        links.update(archive=f"{base}/archive", manifest=f"{base}/manifest")
    return JobOut(
        id=job.id, status=job.status, progress=round(float(job.progress or 0.0), 4), stage=job.stage,  # type: ignore[arg-type]
        attempts=job.attempts, max_attempts=job.max_attempts, error=job.error, created_at=iso(job.created_at) or "",
        started_at=iso(job.started_at), finished_at=iso(job.finished_at), chunks=job.chunks, chunks_3d=job.chunks_3d,
        chunks_2d=job.chunks_2d, triplets=job.triplets, triplets_3d=job.triplets_3d, triplets_2d=job.triplets_2d,
        video_id=job.video_id, input=InputOut(name=job.input_name, bytes=job.input_bytes),
        options=job.options, worker=worker, links=links)


MAX_SEQ = 2**63 - 1
"""Job sequence numbers are signed 64-bit in both stores; a cursor beyond that is not one of ours."""


def encode_page_token(before_seq: int) -> str:
    return base64.urlsafe_b64encode(json.dumps({"v": 1, "before": before_seq}).encode()).decode().rstrip("=")


def decode_page_token(token: str) -> int:
    """The ``before`` cursor of a token; ValueError when it is not one of ours."""
    try:
        raw = base64.urlsafe_b64decode(token + "=" * (-len(token) % 4))
        data = json.loads(raw)
        before = data["before"]
        if data.get("v") != 1 or not isinstance(before, int) or isinstance(before, bool) \
                or not 1 <= before <= MAX_SEQ:
            raise ValueError
        return before
    except (binascii.Error, ValueError, KeyError, TypeError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError("invalid page_token") from e
