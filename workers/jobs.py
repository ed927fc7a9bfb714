"""The job model and the job-store interface shared by the API and the workers.

A job moves ``queued -> running -> succeeded | failed | canceled``. A running job is held by one
worker under a *lease*: a random token plus an expiry time the worker pushes forward by heartbeat.
Every mutation a worker makes (heartbeat, succeed, fail, release) names its token, and the store
applies it only while the job is still ``running`` under that token, so a worker whose lease was
lost (it stalled, the job was canceled, deleted, or re-claimed by another worker) can never
overwrite the newer state. See ``docs/service.md`` for the full queue semantics.

Two implementations share the queries in :mod:`traceforge.workers.sqlstore` (SQLAlchemy Core over the tables
and migrations of :mod:`traceforge.workers.schema`): SQLite (the embedded default) and PostgreSQL (many
machines). :func:`traceforge.workers.stores.open_store` picks one from a URL.
"""

from __future__ import annotations

import abc
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED = "queued", "running", "succeeded", "failed", "canceled"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED)
TERMINAL = (SUCCEEDED, FAILED, CANCELED)

DEFAULT_LEASE_S = 60.0
DEFAULT_HEARTBEAT_S = 10.0
DEFAULT_MAX_ATTEMPTS = 3
DB_FILE = "traceforge.db"


class StoreError(Exception):
    """Base class of the store's own errors."""


class IdempotencyConflict(StoreError):
    """The idempotency key was used before by this owner with a different request body."""


class StateError(StoreError):
    """The job is not in a state that allows the operation (e.g. retry of a running job)."""

    def __init__(self, status: str, message: str):
        self.status = status
        super().__init__(message)


@dataclass
class WorkerInfo:
    """Who holds a lease: shown on running jobs so an operator can find the process."""

    id: str
    host: str
    pid: int


@dataclass
class NewJob:
    """What a submitter provides; the store fills in the rest."""

    id: str
    owner: str
    input_path: str  # relative to the data folder for uploads, absolute for `submit`ted paths
    input_name: str
    input_bytes: int
    video_id: str
    options: dict[str, Any] = field(default_factory=dict)
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    idem_key: str | None = None
    idem_hash: str | None = None
    uploaded: bool = True
    batch: str | None = None


@dataclass
class Job:
    """One row of the ``jobs`` table (times are Unix seconds of the database's clock)."""

    id: str
    seq: int
    owner: str
    status: str
    created_at: float
    input_path: str
    input_name: str
    input_bytes: int
    video_id: str
    options: dict[str, Any]
    attempts: int
    max_attempts: int
    progress: float = 0.0
    stage: str | None = None
    error: str | None = None
    started_at: float | None = None
    finished_at: float | None = None
    chunks: int = 0
    chunks_3d: int = 0
    chunks_2d: int = 0
    triplets: int = 0  # a chunk has one triplet per query frame
    triplets_3d: int = 0
    triplets_2d: int = 0
    lease_token: str | None = None
    lease_expires: float | None = None
    not_before: float | None = None
    worker_id: str | None = None
    worker_host: str | None = None
    worker_pid: int | None = None
    idem_key: str | None = None
    idem_hash: str | None = None
    uploaded: bool = True
    batch: str | None = None
    result_attempt: int | None = None
    claims: int = 0
    """Times the job was claimed, counted across ``:retry`` (which resets ``attempts``): the number
    of the current attempt's folder, so an attempt folder is never reused."""

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "Job":
        known = {f for f in cls.__dataclass_fields__}
        data = {k: v for k, v in row.items() if k in known}
        data["options"] = json.loads(data.get("options") or "{}")
        data["uploaded"] = bool(data.get("uploaded"))
        return cls(**data)

    def resolve_input(self, data_dir: Path) -> Path:
        """The input's path on this machine (uploads are stored relative to the data folder)."""
        return Path(data_dir) / self.input_path


class JobStore(abc.ABC):
    """The durable queue. Implementations must be safe to use from several threads and processes."""

    @abc.abstractmethod
    def init_schema(self) -> None:
        """Create the tables if they do not exist (safe to call concurrently from many processes)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close pooled connections."""

    @abc.abstractmethod
    def ping(self) -> None:
        """Raise if the store cannot be reached (health checks)."""

    # -- submitters and the API --
    @abc.abstractmethod
    def create_job(self, job: NewJob) -> tuple[Job, bool]:
        """Insert a queued job; returns ``(job, created)``. With an idempotency key already used by
        this owner, returns the earlier job and ``False`` when ``idem_hash`` matches, else raises
        :class:`IdempotencyConflict`."""

    @abc.abstractmethod
    def get_job(self, job_id: str) -> Job | None:
        """The job, or None."""

    @abc.abstractmethod
    def list_jobs(self, owner: str | None, status: str | None = None, limit: int = 50,
                  before_seq: int | None = None, batch: str | None = None) -> list[Job]:
        """Jobs newest first; ``before_seq`` continues a previous page (keyset pagination)."""

    @abc.abstractmethod
    def cancel(self, job_id: str) -> Job | None:
        """Queued or running -> canceled (the worker notices at its next heartbeat)."""

    @abc.abstractmethod
    def retry(self, job_id: str) -> Job | None:
        """Failed or canceled -> queued with the attempt count reset; else :class:`StateError`."""

    @abc.abstractmethod
    def delete(self, job_id: str) -> bool:
        """Remove the job's row and events; True if it existed."""

    @abc.abstractmethod
    def counts(self) -> dict[str, int]:
        """Number of jobs per status."""

    @abc.abstractmethod
    def add_counter(self, name: str, value: float) -> None:
        """Add to a named monotonic counter (metrics)."""

    @abc.abstractmethod
    def counters(self) -> dict[str, float]:
        """All counters."""

    @abc.abstractmethod
    def events(self, job_id: str) -> list[dict[str, Any]]:
        """The job's audit trail, oldest first: claimed, lease_expired, failed, retry, succeeded..."""

    # -- workers --
    @abc.abstractmethod
    def claim(self, worker: WorkerInfo, lease_s: float) -> Job | None:
        """Take the oldest runnable job (queued and past its backoff) under a fresh lease."""

    @abc.abstractmethod
    def requeue_expired(self) -> int:
        """Running jobs whose lease expired -> queued (or failed when out of attempts)."""

    @abc.abstractmethod
    def heartbeat(self, job_id: str, token: str, lease_s: float, progress: float | None = None,
                  stage: str | None = None, chunks: int | None = None) -> bool:
        """Extend the lease and record progress; False when the lease is no longer ours."""

    @abc.abstractmethod
    def succeed(self, job_id: str, token: str, summary: dict[str, Any], publish: Callable[[], None]) -> bool:
        """Run ``publish`` and mark the job succeeded in one transaction, only if the lease is ours.

        ``publish`` (the atomic rename of the attempt folder) runs while the row is locked, so a
        job that lost its lease is never published; if it raises, nothing is marked. A
        ``summary["result_attempt"]`` is recorded as the published attempt (with ``--store``, the
        attempt whose uploaded prefix readers read); by default the attempt count is."""

    @abc.abstractmethod
    def fail(self, job_id: str, token: str, error: str, retry: bool, backoff_s: float) -> str | None:
        """Record a failed attempt: re-queued after ``backoff_s`` when ``retry`` and attempts remain,
        else failed. Returns the new status, or None when the lease is no longer ours."""

    @abc.abstractmethod
    def release(self, job_id: str, token: str) -> bool:
        """Give a job back untouched (graceful worker shutdown): queued, attempt not counted."""

    # -- API tokens --
    @abc.abstractmethod
    def add_token(self, token_hash: str, owner: str) -> None:
        """Store a token's hash for ``owner``."""

    @abc.abstractmethod
    def token_owner(self, token_hash: str) -> str | None:
        """The owner of a token hash, or None."""

    @abc.abstractmethod
    def list_tokens(self) -> list[dict[str, Any]]:
        """Owners and creation times of stored tokens (never the hashes' tokens)."""

    @abc.abstractmethod
    def revoke_tokens(self, owner: str) -> int:
        """Delete every token of ``owner``; returns how many."""
