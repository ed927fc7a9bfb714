"""The job store's SQL, shared by the SQLite and PostgreSQL implementations.

Statements are written once with ``?`` placeholders and ``{now}`` for the database clock (so every
machine measures leases on the same clock); a dialect rewrites both. Writes run in explicit
transactions: SQLite takes the database write lock up front (``BEGIN IMMEDIATE``), PostgreSQL locks
rows (``FOR UPDATE``; claimers skip rows others hold with ``SKIP LOCKED``). Either way two claimers
can never take the same job, and a worker's check of its lease token and its write happen
atomically.
"""

from __future__ import annotations

import json
import logging
import uuid
from typing import Any, Callable

from .jobs import (CANCELED, FAILED, QUEUED, RUNNING, STATUSES, SUCCEEDED, IdempotencyConflict, Job,
                   JobStore, NewJob, StateError, WorkerInfo)
from .sqlbase import SqlBase, SqlCursor

log = logging.getLogger(__name__)

_JOB_COLS = ("id, owner, status, created_at, input_path, input_name, input_bytes, uploaded, video_id, "
             "options, batch, idem_key, idem_hash, max_attempts, not_before")


class SqlJobStore(SqlBase, JobStore):
    """The queue in SQL; subclasses add connecting and DDL (see :mod:`workers.sqlite_store`,
    :mod:`workers.pg_store`)."""

    # -- submitters and the API --
    def create_job(self, job: NewJob) -> tuple[Job, bool]:
        with self._tx() as c:
            c.run(f"INSERT INTO jobs ({_JOB_COLS}, attempts, progress, stage) "
                  "VALUES (?, ?, ?, {now}, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, {now}, 0, 0, 'queued') "
                  "ON CONFLICT (owner, idem_key) DO NOTHING",
                  (job.id, job.owner, QUEUED, job.input_path, job.input_name, job.input_bytes,
                   int(job.uploaded), job.video_id, json.dumps(job.options, sort_keys=True), job.batch,
                   job.idem_key, job.idem_hash, job.max_attempts))
            row = c.one("SELECT * FROM jobs WHERE id = ?", (job.id,))
            if row is not None:
                self._event(c, job.id, 0, "created", None)
                return Job.from_row(row), True
            prev = c.one("SELECT * FROM jobs WHERE owner = ? AND idem_key = ?", (job.owner, job.idem_key))
        if prev is None:  # the earlier job was deleted between the two statements
            raise IdempotencyConflict("idempotency key collided with a job that was just deleted; retry")
        if prev["idem_hash"] != job.idem_hash:
            raise IdempotencyConflict(
                f"Idempotency-Key {job.idem_key!r} was already used for job {prev['id']} with a different "
                "request body (file or options)")
        return Job.from_row(prev), False

    def get_job(self, job_id: str) -> Job | None:
        rows = self._query("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return Job.from_row(rows[0]) if rows else None

    def list_jobs(self, owner: str | None, status: str | None = None, limit: int = 50,
                  before_seq: int | None = None, batch: str | None = None) -> list[Job]:
        where, params = [], []
        for col, val in (("owner", owner), ("status", status), ("batch", batch)):
            if val is not None:
                where.append(f"{col} = ?")
                params.append(val)
        if before_seq is not None:
            where.append("seq < ?")
            params.append(before_seq)
        sql = "SELECT * FROM jobs" + (" WHERE " + " AND ".join(where) if where else "")
        rows = self._query(sql + " ORDER BY seq DESC LIMIT ?", (*params, int(limit)))
        return [Job.from_row(r) for r in rows]

    def cancel(self, job_id: str) -> Job | None:
        with self._tx() as c:
            row = c.one("SELECT * FROM jobs WHERE id = ?{for_update}", (job_id,))
            if row is None:
                return None
            if row["status"] in (QUEUED, RUNNING):
                # Clearing the token is what stops the worker: its next heartbeat finds it gone.
                c.run("UPDATE jobs SET status = ?, finished_at = {now}, stage = 'canceled', lease_token = NULL, "
                      "lease_expires = NULL WHERE id = ?", (CANCELED, job_id))
                self._event(c, job_id, row["attempts"], "canceled", f"was {row['status']}")
            row = c.one("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return Job.from_row(row)

    def retry(self, job_id: str) -> Job | None:
        with self._tx() as c:
            row = c.one("SELECT * FROM jobs WHERE id = ?{for_update}", (job_id,))
            if row is None:
                return None
            if row["status"] not in (FAILED, CANCELED):
                raise StateError(row["status"], f"job is {row['status']}; only failed or canceled jobs can be retried")
            c.run("UPDATE jobs SET status = ?, attempts = 0, not_before = {now}, progress = 0, stage = 'queued', "
                  "error = NULL, started_at = NULL, finished_at = NULL, chunks = 0, chunks_3d = 0, "
                  "chunks_2d = 0, triplets = 0, triplets_3d = 0, triplets_2d = 0 WHERE id = ?", (QUEUED, job_id))
            self._event(c, job_id, 0, "retry", f"was {row['status']}")
            row = c.one("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return Job.from_row(row)

    def delete(self, job_id: str) -> bool:
        with self._tx() as c:
            n = c.run("DELETE FROM jobs WHERE id = ?", (job_id,))
            c.run("DELETE FROM job_events WHERE job_id = ?", (job_id,))
        return n > 0

    def counts(self) -> dict[str, int]:
        out = dict.fromkeys(STATUSES, 0)
        for r in self._query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status"):
            out[r["status"]] = int(r["n"])
        return out

    def add_counter(self, name: str, value: float) -> None:
        with self._tx() as c:
            self._add_counter(c, name, value)

    def _add_counter(self, c: "SqlCursor", name: str, value: float) -> None:
        c.run("INSERT INTO counters (name, value) VALUES (?, ?) "
              "ON CONFLICT (name) DO UPDATE SET value = counters.value + excluded.value", (name, float(value)))

    def counters(self) -> dict[str, float]:
        return {r["name"]: float(r["value"]) for r in self._query("SELECT name, value FROM counters")}

    def events(self, job_id: str) -> list[dict[str, Any]]:
        return self._query("SELECT at, attempt, kind, detail FROM job_events WHERE job_id = ? ORDER BY seq",
                           (job_id,))

    def _event(self, c: "SqlCursor", job_id: str, attempt: int, kind: str, detail: str | None) -> None:
        c.run("INSERT INTO job_events (job_id, at, attempt, kind, detail) VALUES (?, {now}, ?, ?, ?)",
              (job_id, attempt, kind, detail))

    # -- workers --
    def claim(self, worker: WorkerInfo, lease_s: float) -> Job | None:
        # A read first: idle workers polling must not take SQLite's write lock (or PG row locks).
        if not self._query("SELECT 1 AS x FROM jobs WHERE (status = ? AND not_before <= {now}) "
                           "OR (status = ? AND lease_expires < {now}) LIMIT 1", (QUEUED, RUNNING)):
            return None
        with self._tx() as c:
            self._requeue_expired(c)
            row = c.one("SELECT id, attempts FROM jobs WHERE status = ? AND not_before <= {now} "
                        "ORDER BY seq LIMIT 1{skip_locked}", (QUEUED,))
            if row is None:
                return None
            token = uuid.uuid4().hex
            # Claims so far, retries included: the attempt folder's number, never reused (a canceled
            # worker may still be inside the previous one).
            runs = c.one("SELECT COUNT(*) AS n FROM job_events WHERE job_id = ? AND kind = 'claimed'", (row["id"],))
            c.run("UPDATE jobs SET status = ?, attempts = attempts + 1, lease_token = ?, lease_expires = {now} + ?, "
                  "worker_id = ?, worker_host = ?, worker_pid = ?, started_at = {now}, finished_at = NULL, "
                  "progress = 0, stage = 'starting' WHERE id = ?",
                  (RUNNING, token, float(lease_s), worker.id, worker.host, worker.pid, row["id"]))
            self._event(c, row["id"], row["attempts"] + 1, "claimed", f"{worker.id} {worker.host} pid {worker.pid}")
            job = Job.from_row(c.one("SELECT * FROM jobs WHERE id = ?", (row["id"],)))
        job.run_no = int(runs["n"]) + 1
        return job

    def requeue_expired(self) -> int:
        if not self._query("SELECT 1 AS x FROM jobs WHERE status = ? AND lease_expires < {now} LIMIT 1", (RUNNING,)):
            return 0
        with self._tx() as c:
            return self._requeue_expired(c)

    def _requeue_expired(self, c: "SqlCursor") -> int:
        rows = c.all("SELECT id, attempts, max_attempts FROM jobs WHERE status = ? AND lease_expires < {now}"
                     "{skip_locked}", (RUNNING,))
        for r in rows:
            why = (f"attempt {r['attempts']} of {r['max_attempts']} lost its worker: the lease expired without a "
                   "heartbeat (worker killed, hung or cut off)")
            if r["attempts"] >= r["max_attempts"]:
                c.run("UPDATE jobs SET status = ?, error = ?, finished_at = {now}, stage = 'failed', "
                      "lease_token = NULL, lease_expires = NULL WHERE id = ?", (FAILED, why, r["id"]))
            else:
                c.run("UPDATE jobs SET status = ?, error = ?, not_before = {now}, stage = 'queued', "
                      "lease_token = NULL, lease_expires = NULL WHERE id = ?", (QUEUED, why, r["id"]))
            self._event(c, r["id"], r["attempts"], "lease_expired", why)
        return len(rows)

    def heartbeat(self, job_id: str, token: str, lease_s: float, progress: float | None = None,
                  stage: str | None = None, chunks: int | None = None) -> bool:
        with self._tx() as c:
            n = c.run("UPDATE jobs SET lease_expires = {now} + ?, progress = COALESCE(?, progress), "
                      "stage = COALESCE(?, stage), chunks = COALESCE(?, chunks) "
                      "WHERE id = ? AND lease_token = ? AND status = ?",
                      (float(lease_s), progress, stage, chunks, job_id, token, RUNNING))
        return n == 1

    def _locked_own(self, c: "SqlCursor", job_id: str, token: str) -> dict[str, Any] | None:
        row = c.one("SELECT * FROM jobs WHERE id = ?{for_update}", (job_id,))
        if row is None or row["status"] != RUNNING or row["lease_token"] != token:
            return None
        return row

    def succeed(self, job_id: str, token: str, summary: dict[str, Any], publish: Callable[[], None]) -> bool:
        with self._tx() as c:
            row = self._locked_own(c, job_id, token)
            if row is None:
                return False
            publish()
            c.run("UPDATE jobs SET status = ?, finished_at = {now}, progress = 1, stage = 'done', error = NULL, "
                  "chunks = ?, chunks_3d = ?, chunks_2d = ?, triplets = ?, triplets_3d = ?, triplets_2d = ?, "
                  "lease_token = NULL, lease_expires = NULL, result_attempt = attempts WHERE id = ?",
                  (SUCCEEDED, int(summary.get("chunks", 0)), int(summary.get("chunks_3d", 0)),
                   int(summary.get("chunks_2d", 0)), int(summary.get("triplets", 0)),
                   int(summary.get("triplets_3d", 0)), int(summary.get("triplets_2d", 0)), job_id))
            self._event(c, job_id, row["attempts"], "succeeded", None)
            for name, value in summary.get("counters", {}).items():
                self._add_counter(c, name, value)
        return True

    def fail(self, job_id: str, token: str, error: str, retry: bool, backoff_s: float) -> str | None:
        with self._tx() as c:
            row = self._locked_own(c, job_id, token)
            if row is None:
                return None
            if retry and row["attempts"] < row["max_attempts"]:
                status = QUEUED
                c.run("UPDATE jobs SET status = ?, error = ?, not_before = {now} + ?, stage = 'retry_wait', "
                      "lease_token = NULL, lease_expires = NULL WHERE id = ?", (QUEUED, error, float(backoff_s), job_id))
            else:
                status = FAILED
                c.run("UPDATE jobs SET status = ?, error = ?, finished_at = {now}, stage = 'failed', "
                      "lease_token = NULL, lease_expires = NULL WHERE id = ?", (FAILED, error, job_id))
            self._event(c, job_id, row["attempts"], "failed" if status == FAILED else "retry_scheduled", error)
        return status

    def release(self, job_id: str, token: str) -> bool:
        with self._tx() as c:
            row = self._locked_own(c, job_id, token)
            if row is None:
                return False
            c.run("UPDATE jobs SET status = ?, attempts = attempts - 1, not_before = {now}, stage = 'queued', "
                  "lease_token = NULL, lease_expires = NULL WHERE id = ?", (QUEUED, job_id))
            self._event(c, job_id, row["attempts"], "released", "worker shut down")
        return True

    # -- API tokens --
    def add_token(self, token_hash: str, owner: str) -> None:
        with self._tx() as c:
            c.run("INSERT INTO api_tokens (hash, owner, created_at) VALUES (?, ?, {now})", (token_hash, owner))

    def token_owner(self, token_hash: str) -> str | None:
        rows = self._query("SELECT owner FROM api_tokens WHERE hash = ?", (token_hash,))
        return rows[0]["owner"] if rows else None

    def list_tokens(self) -> list[dict[str, Any]]:
        return self._query("SELECT owner, created_at FROM api_tokens ORDER BY created_at")

    def revoke_tokens(self, owner: str) -> int:
        with self._tx() as c:
            return c.run("DELETE FROM api_tokens WHERE owner = ?", (owner,))
