"""The job store's queries, shared by the SQLite and PostgreSQL implementations (SQLAlchemy Core).

Writes run in explicit transactions (:meth:`SqlBase._tx`): SQLite holds the database write lock for
the whole transaction, PostgreSQL locks rows (``FOR UPDATE``; claimers skip rows others hold with
``SKIP LOCKED``). Either way two claimers can never take the same job, and a worker's check of its
lease token and its write happen atomically.
"""

from __future__ import annotations

import json
import logging
import uuid
from typing import Any, Callable

from sqlalchemy import and_, delete, func, or_, select, update
from sqlalchemy.engine import Connection

from .jobs import (CANCELED, FAILED, QUEUED, RUNNING, STATUSES, SUCCEEDED, IdempotencyConflict, Job,
                   JobStore, NewJob, StateError, WorkerInfo)
from .schema import api_tokens, counters, job_events, jobs
from .sqlbase import SqlBase, all_rows, one
from .text import printable

log = logging.getLogger(__name__)

c_ = jobs.c


class SqlJobStore(SqlBase, JobStore):
    """The queue in SQL; subclasses add the engine and dialect (see :mod:`traceforge.workers.sqlite_store`,
    :mod:`traceforge.workers.pg_store`)."""

    def _insert(self, table):  # the dialect's INSERT, which knows ON CONFLICT
        raise NotImplementedError

    def _locked(self, conn: Connection, job_id: str) -> dict[str, Any] | None:
        return one(conn, select(jobs).where(c_.id == job_id).with_for_update())

    def _job(self, conn: Connection, job_id: str) -> Job:
        return Job.from_row(one(conn, select(jobs).where(c_.id == job_id)))

    # -- submitters and the API --
    def create_job(self, job: NewJob) -> tuple[Job, bool]:
        values = dict(id=job.id, owner=job.owner, status=QUEUED, created_at=self.now, input_path=job.input_path,
                      input_name=job.input_name, input_bytes=job.input_bytes, uploaded=int(job.uploaded),
                      video_id=job.video_id, options=json.dumps(job.options, sort_keys=True), batch=job.batch,
                      idem_key=job.idem_key, idem_hash=job.idem_hash, max_attempts=job.max_attempts,
                      not_before=self.now, attempts=0, progress=0, stage="queued")
        with self._tx() as conn:
            conn.execute(self._insert(jobs).values(**values).on_conflict_do_nothing(index_elements=["owner", "idem_key"]))
            row = one(conn, select(jobs).where(c_.id == job.id))
            if row is not None:
                self._event(conn, job.id, 0, "created", None)
                return Job.from_row(row), True
            prev = one(conn, select(jobs).where(c_.owner == job.owner, c_.idem_key == job.idem_key))
        if prev is None:  # the earlier job was deleted between the two statements
            raise IdempotencyConflict("idempotency key collided with a job that was just deleted; retry")
        if prev["idem_hash"] != job.idem_hash:
            raise IdempotencyConflict(
                f"Idempotency-Key {job.idem_key!r} was already used for job {prev['id']} with a different "
                "request body (file or options)")
        return Job.from_row(prev), False

    def get_job(self, job_id: str) -> Job | None:
        rows = self._rows(select(jobs).where(c_.id == job_id))
        return Job.from_row(rows[0]) if rows else None

    def list_jobs(self, owner: str | None, status: str | None = None, limit: int = 50,
                  before_seq: int | None = None, batch: str | None = None) -> list[Job]:
        q = select(jobs)
        for col, val in ((c_.owner, owner), (c_.status, status), (c_.batch, batch)):
            if val is not None:
                q = q.where(col == val)
        if before_seq is not None:
            q = q.where(c_.seq < before_seq)
        return [Job.from_row(r) for r in self._rows(q.order_by(c_.seq.desc()).limit(int(limit)))]

    def cancel(self, job_id: str) -> Job | None:
        with self._tx() as conn:
            row = self._locked(conn, job_id)
            if row is None:
                return None
            if row["status"] in (QUEUED, RUNNING):
                # Clearing the token is what stops the worker: its next heartbeat finds it gone.
                conn.execute(update(jobs).where(c_.id == job_id).values(
                    status=CANCELED, finished_at=self.now, stage="canceled", lease_token=None, lease_expires=None))
                self._event(conn, job_id, row["attempts"], "canceled", f"was {row['status']}")
            return self._job(conn, job_id)

    def retry(self, job_id: str) -> Job | None:
        with self._tx() as conn:
            row = self._locked(conn, job_id)
            if row is None:
                return None
            if row["status"] not in (FAILED, CANCELED):
                raise StateError(row["status"], f"job is {row['status']}; only failed or canceled jobs can be retried")
            conn.execute(update(jobs).where(c_.id == job_id).values(
                status=QUEUED, attempts=0, not_before=self.now, progress=0, stage="queued", error=None,
                started_at=None, finished_at=None, chunks=0, chunks_3d=0, chunks_2d=0, triplets=0, triplets_3d=0,
                triplets_2d=0))
            self._event(conn, job_id, 0, "retry", f"was {row['status']}")
            return self._job(conn, job_id)

    def delete(self, job_id: str) -> bool:
        with self._tx() as conn:
            n = conn.execute(delete(jobs).where(c_.id == job_id)).rowcount
            conn.execute(delete(job_events).where(job_events.c.job_id == job_id))
        return n > 0

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(STATUSES, 0)
        for r in self._rows(select(c_.status, func.count().label("n")).group_by(c_.status)):
            out[r["status"]] = int(r["n"])
        return out

    def add_counter(self, name: str, value: float) -> None:
        with self._tx() as conn:
            self._add_counter(conn, name, value)

    def _add_counter(self, conn: Connection, name: str, value: float) -> None:
        ins = self._insert(counters).values(name=name, value=float(value))
        conn.execute(ins.on_conflict_do_update(index_elements=["name"],
                                               set_={"value": counters.c.value + ins.excluded.value}))

    def counters(self) -> dict[str, float]:
        return {r["name"]: float(r["value"]) for r in self._rows(select(counters))}

    def events(self, job_id: str) -> list[dict[str, Any]]:
        e = job_events.c
        return self._rows(select(e.at, e.attempt, e.kind, e.detail).where(e.job_id == job_id).order_by(e.seq))

    def _event(self, conn: Connection, job_id: str, attempt: int, kind: str, detail: str | None) -> None:
        conn.execute(job_events.insert().values(job_id=job_id, at=self.now, attempt=attempt, kind=kind,
                                                detail=printable(detail)))

    # -- workers --
    def _runnable(self):
        return or_(and_(c_.status == QUEUED, c_.not_before <= self.now),
                   and_(c_.status == RUNNING, c_.lease_expires < self.now))

    def claim(self, worker: WorkerInfo, lease_s: float) -> Job | None:
        # A read first: idle workers polling must not take SQLite's write lock (or PG row locks).
        if not self._rows(select(c_.seq).where(self._runnable()).limit(1)):
            return None
        with self._tx() as conn:
            self._requeue_expired(conn)
            row = one(conn, select(c_.id, c_.attempts).where(c_.status == QUEUED, c_.not_before <= self.now)
                      .order_by(c_.seq).limit(1).with_for_update(skip_locked=True))
            if row is None:
                return None
            # ``claims`` counts across :retry (which resets ``attempts``): the attempt folder's number,
            # never reused, since a canceled worker may still be inside the previous one.
            conn.execute(update(jobs).where(c_.id == row["id"]).values(
                status=RUNNING, attempts=c_.attempts + 1, claims=c_.claims + 1, lease_token=uuid.uuid4().hex,
                lease_expires=self.now + float(lease_s), worker_id=worker.id, worker_host=worker.host,
                worker_pid=worker.pid, started_at=self.now, finished_at=None, progress=0, stage="starting"))
            self._event(conn, row["id"], row["attempts"] + 1, "claimed", f"{worker.id} {worker.host} pid {worker.pid}")
            return self._job(conn, row["id"])

    def requeue_expired(self) -> int:
        if not self._rows(select(c_.seq).where(c_.status == RUNNING, c_.lease_expires < self.now).limit(1)):
            return 0
        with self._tx() as conn:
            return self._requeue_expired(conn)

    def _requeue_expired(self, conn: Connection) -> int:
        rows = all_rows(conn, select(c_.id, c_.attempts, c_.max_attempts)
                        .where(c_.status == RUNNING, c_.lease_expires < self.now).with_for_update(skip_locked=True))
        for r in rows:
            why = (f"attempt {r['attempts']} of {r['max_attempts']} lost its worker: the lease expired without a "
                   "heartbeat (worker killed, hung or cut off)")
            lost = dict(error=why, lease_token=None, lease_expires=None)
            if r["attempts"] >= r["max_attempts"]:
                lost.update(status=FAILED, finished_at=self.now, stage="failed")
            else:
                lost.update(status=QUEUED, not_before=self.now, stage="queued")
            conn.execute(update(jobs).where(c_.id == r["id"]).values(**lost))
            self._event(conn, r["id"], r["attempts"], "lease_expired", why)
        return len(rows)

    def heartbeat(self, job_id: str, token: str, lease_s: float, progress: float | None = None,
                  stage: str | None = None, chunks: int | None = None) -> bool:
        values: dict[str, Any] = {"lease_expires": self.now + float(lease_s)}
        for key, val in (("progress", progress), ("stage", stage), ("chunks", chunks)):
            if val is not None:
                values[key] = val
        with self._tx() as conn:
            n = conn.execute(update(jobs).where(c_.id == job_id, c_.lease_token == token, c_.status == RUNNING)
                             .values(**values)).rowcount
        return n == 1

    def _locked_own(self, conn: Connection, job_id: str, token: str) -> dict[str, Any] | None:
        row = self._locked(conn, job_id)
        if row is None or row["status"] != RUNNING or row["lease_token"] != token:
            return None
        return row

    def succeed(self, job_id: str, token: str, summary: dict[str, Any], publish: Callable[[], None]) -> bool:
        with self._tx() as conn:
            row = self._locked_own(conn, job_id, token)
            if row is None:
                return False
            publish()
            conn.execute(update(jobs).where(c_.id == job_id).values(
                status=SUCCEEDED, finished_at=self.now, progress=1, stage="done", error=None,
                chunks=int(summary.get("chunks", 0)), chunks_3d=int(summary.get("chunks_3d", 0)),
                chunks_2d=int(summary.get("chunks_2d", 0)), triplets=int(summary.get("triplets", 0)),
                triplets_3d=int(summary.get("triplets_3d", 0)), triplets_2d=int(summary.get("triplets_2d", 0)),
                lease_token=None, lease_expires=None,
                result_attempt=summary.get("result_attempt", c_.attempts)))
            self._event(conn, job_id, row["attempts"], "succeeded", None)
            for name, value in summary.get("counters", {}).items():
                self._add_counter(conn, name, value)
        return True

    def fail(self, job_id: str, token: str, error: str, retry: bool, backoff_s: float) -> str | None:
        error = printable(error)  # a job's text may carry a NUL, which PostgreSQL refuses
        with self._tx() as conn:
            row = self._locked_own(conn, job_id, token)
            if row is None:
                return None
            done = dict(error=error, lease_token=None, lease_expires=None)
            if retry and row["attempts"] < row["max_attempts"]:
                status = QUEUED
                done.update(status=QUEUED, not_before=self.now + float(backoff_s), stage="retry_wait")
            else:
                status = FAILED
                done.update(status=FAILED, finished_at=self.now, stage="failed")
            conn.execute(update(jobs).where(c_.id == job_id).values(**done))
            self._event(conn, job_id, row["attempts"], "failed" if status == FAILED else "retry_scheduled", error)
        return status

    def release(self, job_id: str, token: str) -> bool:
        with self._tx() as conn:
            row = self._locked_own(conn, job_id, token)
            if row is None:
                return False
            conn.execute(update(jobs).where(c_.id == job_id).values(
                status=QUEUED, attempts=c_.attempts - 1, not_before=self.now, stage="queued", lease_token=None,
                lease_expires=None))
            self._event(conn, job_id, row["attempts"], "released", "worker shut down")
        return True

    # -- API tokens --
    def add_token(self, token_hash: str, owner: str) -> None:
        with self._tx() as conn:
            conn.execute(api_tokens.insert().values(hash=token_hash, owner=owner, created_at=self.now))

    def token_owner(self, token_hash: str) -> str | None:
        rows = self._rows(select(api_tokens.c.owner).where(api_tokens.c.hash == token_hash))
        return rows[0]["owner"] if rows else None

    def list_tokens(self) -> list[dict[str, Any]]:
        t = api_tokens.c
        return self._rows(select(t.owner, t.created_at).order_by(t.created_at))

    def revoke_tokens(self, owner: str) -> int:
        with self._tx() as conn:
            return conn.execute(delete(api_tokens).where(api_tokens.c.owner == owner)).rowcount
