"""The worker loop: claim a job, run :func:`traceforge.pipeline.process_input` under a lease, publish.

Outcomes of one attempt:

- success: the attempt folder gets its archive and is published in the same store transaction that
  checks the lease and marks the job ``succeeded`` (by rename in the data folder; with ``--store``,
  uploaded first and published by the row naming it, :mod:`traceforge.workers.objstore`);
- ``InputError`` (or a bad config / unknown backend): ``failed`` at once, no retry;
- any other exception: re-queued with exponential backoff until ``max_attempts``, then ``failed``;
- canceled, deleted or lease lost: the attempt folder is discarded, the store is not touched (a
  pipeline that does not reach its next chunk within ``cancel_grace_s`` is abandoned by exiting the
  process, which ``serve`` replaces);
- worker shutting down (SIGTERM): the job is released to the queue without using an attempt.

A worker killed outright leaves its attempt folder behind; the job's lease expires, the job runs
again in a fresh folder, and the folders of dead attempts are removed when the job ends.
"""

from __future__ import annotations

import logging
import os
import random
import signal
import threading
from pathlib import Path
from typing import Any, Callable

from traceforge.config import to_dict
from traceforge.job_config import public_config

from .jobs import Job, JobStore, WorkerInfo
from .layout import AttemptDirError, finish_attempt
from .storage import open_storage
from .stores import open_store
from .lease import Lease
from .settings import WorkerSettings, base_config

log = logging.getLogger(__name__)

EXIT_STUCK = 75  # EX_TEMPFAIL: the process gave up on a job that would not stop


def job_config(base: Any, options: dict[str, Any]) -> Any:
    """The pipeline config of one job: the worker's base config, the job's partial ``config``
    merged over it, then the ``pose``/``tracker``/topic options.

    The job's ``config`` is checked against the allow-list here as well as at upload
    (:mod:`traceforge.job_config`): a job may never set the operator's endpoints, variables or paths,
    even one queued before the check existed. A refused key fails the job (``ConfigError``).
    """
    from traceforge.config import deep_merge, from_dict, to_dict
    from traceforge.job_config import check_job_config

    merged = deep_merge(to_dict(base), check_job_config(options.get("config"), "options.config"))
    cfg = from_dict(merged)
    for key in ("pose", "tracker", "color_topic", "depth_topic"):
        if options.get(key):
            setattr(cfg, key, options[key])
    return cfg


def is_permanent(e: BaseException) -> bool:
    """Errors that fail the job at once: retrying cannot help."""
    from traceforge.errors import is_setup_error
    from traceforge.io.errors import InputError

    return isinstance(e, (InputError, AttemptDirError)) or is_setup_error(e)


def describe(e: BaseException, job: Job, input_path: Path, data_dir: Path | None = None) -> str:
    """A one-line reason naming the user's files by their names, never by the server's paths: the
    input, its sidecar and anything else under the job's input folder appear as bare file names, and
    other paths under the data folder as ``DATA/...``."""
    from traceforge.io.errors import InputError

    from traceforge.errors import is_setup_error

    msg = str(e) if isinstance(e, (InputError, AttemptDirError)) or is_setup_error(e) else f"{type(e).__name__}: {e}"
    msg = msg.replace(str(input_path), job.input_name).replace(f"{input_path.parent}{os.sep}", "")
    if data_dir is not None:
        for d in {str(Path(data_dir)), str(Path(data_dir).resolve())}:
            msg = msg.replace(d, "DATA")
    return msg


class Worker:
    """One worker process's loop. ``stop`` ends it after the current job (which is released)."""

    def __init__(self, settings: WorkerSettings, store: JobStore | None = None):
        self.s = settings
        self.store = store or open_store(settings.data_dir, settings.db_url)
        self.files = open_storage(settings.data_dir, settings.store_url)  # the data folder, or --store
        self.info = WorkerInfo(settings.worker_id, settings.host, os.getpid())
        self.stop = threading.Event()
        self.jobs_done = 0
        self.after_job: Callable[[], None] | None = None
        self._base_cfg: Any = None

    def base_config(self) -> Any:
        if self._base_cfg is None:
            self._base_cfg = base_config(self.s)
        return self._base_cfg

    def run(self) -> int:
        """Claim and run jobs until stopped; returns the number of jobs run."""
        log.info("worker %s (pid %d) on %s: polling %s", self.info.id, self.info.pid, self.info.host, self.store)
        while not self.stop.is_set():
            if self.s.parent_pid and os.getppid() != self.s.parent_pid:
                log.warning("worker %s: parent %d is gone; exiting", self.info.id, self.s.parent_pid)
                break
            try:
                job = self.store.claim(self.info, self.s.lease_s)
            except Exception as e:  # noqa: BLE001 - a store outage must not kill the worker
                log.warning("worker %s: claim failed: %s", self.info.id, e)
                job = None
            if job is None:
                if self.s.exit_when_idle:
                    break
                # Jitter keeps many idle workers from polling in lock-step.
                self.stop.wait(self.s.poll_s * random.uniform(0.8, 1.2))
                continue
            self.run_job(job)
            self.jobs_done += 1
            if self.after_job is not None:
                self.after_job()
            if self.s.max_jobs and self.jobs_done >= self.s.max_jobs:
                break
        return self.jobs_done

    def run_job(self, job: Job) -> str:
        """Run one claimed job to an outcome; returns it (succeeded, failed, queued, released, lost)."""
        from traceforge.pipeline import Canceled, process_input

        att = self.files.attempt(job)
        token = job.lease_token or ""
        outcome = "lost"
        log.info("job %s attempt %d (run %d): %s", job.id, job.attempts, job.claims, job.input_name)
        with Lease(self.store, job, self.s.lease_s, self.s.heartbeat_s, self.s.cancel_check_s, self.stop,
                   grace_s=self.s.cancel_grace_s, on_stuck=lambda: self._abandon(job, token, att)) as lease:
            try:
                att.prepare()
                cfg = job_config(self.base_config(), job.options)
                manifest = process_input(att.input_path, att.work, job.video_id, cfg, progress=lease.on_progress,
                                         should_cancel=lease.should_cancel, source_name=job.input_name,
                                         saved_config=public_config(to_dict(cfg)))
                lease.set_stage("archiving")
                finish_attempt(att.work, job.id, job.attempts, job.video_id, manifest)
                summary = {**_summary(manifest), **att.stage()}
                ok = self.store.succeed(job.id, token, summary, att.publish)
                outcome = "succeeded" if ok else "lost"
            except Canceled:
                if self.stop.is_set() and not lease.lost.is_set() and self.store.release(job.id, token):
                    outcome = "released"
            except Exception as e:  # noqa: BLE001 - every failure becomes the job's recorded error
                outcome = self._record_failure(job, token, e, att.input_path)
        if outcome == "lost":
            log.info("job %s attempt %d: not published (%s)", job.id, job.attempts, lease.lost_reason or "lease lost")
        att.clean_up(outcome, lambda: self._current(job))
        log.info("job %s attempt %d: %s", job.id, job.attempts, outcome)
        return outcome

    def _current(self, job: Job) -> Job | None | bool:
        """The job's row now: None when it was deleted, False when the store cannot say."""
        try:
            return self.store.get_job(job.id)
        except Exception:  # noqa: BLE001 - cleanup is best effort
            return False

    def _abandon(self, job: Job, token: str, att: Any) -> None:
        """The pipeline ignores a stop request (a long chunk): give the job back and end the process."""
        if self.stop.is_set():
            try:
                self.store.release(job.id, token)
            except Exception:  # noqa: BLE001 - the lease then expires instead
                pass
        att.abandon()
        logging.shutdown()
        os._exit(EXIT_STUCK)

    def _record_failure(self, job: Job, token: str, e: Exception, input_path: Path) -> str:
        try:
            current = self.store.get_job(job.id)
        except Exception:  # noqa: BLE001 - fail() below reports the outage
            current = job
        if current is None or current.lease_token != token:
            # Deleted or canceled under us: its files vanished mid-write, which is no error of the job's.
            log.info("job %s attempt %d: stopped (%s)", job.id, job.attempts, "deleted" if current is None
                     else current.status)
            return "lost"
        permanent = is_permanent(e)
        reason = describe(e, job, input_path, self.s.data_dir)
        if permanent:
            log.info("job %s: bad input: %s", job.id, reason)
        else:
            log.exception("job %s attempt %d failed", job.id, job.attempts)
        backoff = min(self.s.backoff_max_s, self.s.backoff_s * 2 ** max(0, job.attempts - 1))
        try:
            status = self.store.fail(job.id, token, reason, retry=not permanent,
                                     backoff_s=backoff * random.uniform(0.9, 1.1))
        except Exception:  # noqa: BLE001 - a failed write must not end the worker (and every job after it)
            # The lease then expires and the job is re-queued (or failed on its last attempt).
            log.exception("job %s attempt %d: its failure could not be recorded", job.id, job.attempts)
            return "lost"
        return status or "lost"


def _summary(manifest: dict[str, Any]) -> dict[str, Any]:
    """Chunk and triplet counts for the job row and metric counters, committed with the success.
    A chunk is 3D when its first triplet (from the chunk's start) is."""
    chunks = manifest.get("chunks", [])
    c3d = sum(c.get("mode") == "3d" for c in chunks)
    counters: dict[str, float] = {"jobs_succeeded": 1, "chunks": manifest.get("n_chunks", 0),
                                  "triplets": manifest.get("n_triplets", 0),
                                  "job_seconds_sum": float(manifest.get("wall_s", 0.0)), "job_seconds_count": 1}
    for stage, sec in (manifest.get("timings_s") or {}).items():
        counters[f"stage_seconds_sum:{stage}"] = float(sec)
        counters[f"stage_seconds_count:{stage}"] = 1
    return {"chunks": len(chunks), "chunks_3d": c3d, "chunks_2d": len(chunks) - c3d,
            "triplets": manifest.get("n_triplets", 0), "triplets_3d": manifest.get("n_3d", 0),
            "triplets_2d": manifest.get("n_2d", 0), "counters": counters}


def _preload() -> None:
    """Import the pipeline and native libraries that install their own signal handlers before ours.

    pycolmap's glog installs a handler for SIGTERM (it prints a stack trace and kills the process)
    when it is imported; loaded lazily inside a job, it would turn a graceful stop into a crash.
    """
    import importlib.util

    import traceforge.pipeline  # noqa: F401

    if importlib.util.find_spec("pycolmap") is not None:
        import pycolmap  # noqa: F401


def run_worker(settings: WorkerSettings) -> int:
    """Entry point of ``traceforge worker``: SIGTERM/SIGINT stop it gracefully."""
    if settings.nice:
        os.nice(settings.nice)
    _preload()
    worker = Worker(settings)
    worker.files.check()  # a missing bucket or refused credentials: one line, before any job is claimed

    def _stop(signum: int, _frame: Any) -> None:
        log.info("worker %s: signal %d, stopping", worker.info.id, signum)
        worker.stop.set()

    def install() -> None:
        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)

    install()
    # A backend imported during a job may have replaced them again (see _preload): re-assert.
    worker.after_job = install
    try:
        worker.run()
    finally:
        worker.store.close()
    return 0
