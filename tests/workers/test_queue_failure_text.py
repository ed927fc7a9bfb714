"""Recording a job's failure (issue 32, row 1), over both stores: text with control characters is
stored escaped (PostgreSQL refuses NUL), and a write that fails anyway never ends the worker."""

from __future__ import annotations

import uuid

from traceforge.workers.jobs import FAILED, WorkerInfo
from traceforge.workers.schema import job_events
from traceforge.workers.settings import WorkerSettings
from traceforge.workers.worker import Worker

WORKER = WorkerInfo("w1", "host", 1)


def _claimed(store, new_job):
    job = store.create_job(new_job(id=uuid.uuid4().hex, max_attempts=1))[0]
    claimed = store.claim(WORKER, 30)
    assert claimed.id == job.id
    return claimed


def test_control_characters_are_stored_escaped(store, new_job):
    job = _claimed(store, new_job)
    error = "rec.mcap: colour topic 'x\x00y' not found\nnext line \x1b[31m \ud800"
    assert store.fail(job.id, job.lease_token, error, retry=False, backoff_s=0) == FAILED
    got = store.get_job(job.id)
    assert got.error == "rec.mcap: colour topic 'x\\x00y' not found\\x0anext line \\x1b[31m \\ud800", got.error
    assert store.events(job.id)[-1]["detail"] == got.error


def test_a_failed_write_of_a_failure_does_not_end_the_worker(store_url, store, new_job, fast_cfg):
    data, url = store_url
    job = _claimed(store, new_job)
    worker = Worker(WorkerSettings(data_dir=data, db_url=url, config_path=fast_cfg), store)
    job_events.drop(store.engine)  # the store breaks under the worker: its audit table is gone
    outcome = worker._record_failure(job, job.lease_token, RuntimeError("boom"), data / "clip.mp4")
    assert outcome == "lost"  # the lease runs out and the queue takes the job back
    assert store.get_job(job.id).status == "running"  # the failed transaction changed nothing
