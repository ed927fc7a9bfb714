"""Inputs and results in object storage (``serve --store s3://bucket/prefix``), through :mod:`traceforge.fs`.

::

    STORE/jobs/<id>/input/<name>            the upload, and its sidecar <stem>.json
    STORE/jobs/<id>/attempts/<n>/           attempt n: <video_id>/ (storage contract), archive.tar, result.json
    DATA/scratch/<id>/<n>/                  a worker's local copy while it runs: input/, attempt/

Object stores have no rename, so the job's row is the commit point. A worker downloads the input
into its scratch folder, runs the pipeline and builds the archive there as on disk, checks the folder
(:func:`traceforge.workers.layout.verify_attempt`), uploads it to ``attempts/<n>/`` (every file first,
then ``<video_id>/manifest.json``, then ``result.json``), and only then marks the job succeeded with
``result_attempt = n``, in the store transaction that checks its lease. Readers read only the prefix
of the attempt the row names, so they see no result or a complete one; a worker that lost its lease
never reaches the row, and its prefix is removed (best effort). Credentials and the endpoint come
from the environment, as everywhere in :mod:`traceforge.fs`; none is ever logged or stored.
"""

from __future__ import annotations

import errno
import json
import logging
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from traceforge.fs import MANIFEST, StorageError, check_bucket, explain, fetch, is_url, open_url, retry_seconds, \
    retrying

from .jobs import SUCCEEDED, Job
from .layout import RESULT_INFO, JobPaths, make_attempt_dir, remove_older, verify_attempt

log = logging.getLogger(__name__)
API_RETRY_S = 10.0  # a request waits this long at most for an unreachable store (its thread is held meanwhile)


def _api_s() -> float:
    """How long a request waits out an unreachable store: ``TRACEFORGE_STORAGE_RETRY_S``, at most 10 s."""
    return min(retry_seconds(), API_RETRY_S)


class StoreUnavailable(RuntimeError):
    """The store failed a request (after the waits of :func:`traceforge.fs.retrying`): a transient
    failure, for the job (retried) or the request (503). Its text names no bucket, key or secret."""


def _fault(url: str, e: BaseException) -> StoreUnavailable:
    """Log the store's failure for the operator (with the URL) and return one for the user (without)."""
    log.warning("object storage: %s", explain(url, e))
    return StoreUnavailable(explain("object storage", e))


@dataclass(frozen=True)
class ObjectRef:
    """One stored object, as :func:`traceforge.service.filesend.send_file` sends it."""

    fs: Any
    path: str
    size: int
    mtime: float

    def open(self):
        """A seekable binary file; every read is one ranged GET of what it asks (no read-ahead)."""
        return self.fs.open(self.path, "rb", cache_type="none", size=self.size)


class ObjectStorage:
    """A job's input and attempts under ``STORE/jobs/<id>/`` (see the module's description)."""

    def __init__(self, url: str, data_dir: Path):
        self.url = url.rstrip("/")
        if not is_url(self.url) or not self.url.split("://", 1)[1].strip("/"):
            raise StorageError(f"--store {url!r}: expected an object-storage URL such as s3://bucket/prefix")
        # No listings cache: other processes write the objects this one reads.
        self.fs, root = open_url(self.url, use_listings_cache=False)
        self.root = root.rstrip("/")
        self.data_dir = Path(data_dir)

    def __str__(self) -> str:
        return self.url

    def key(self, job_id: str, *parts: str) -> str:
        return "/".join((self.root, "jobs", job_id, *parts))

    def check(self) -> None:
        """One cheap listing of the bucket: a :class:`StorageError` (one line) when it is missing or
        the credentials are refused."""
        check_bucket(self.fs, self.root, self.url)

    def location(self, job_id: str) -> str:
        return f"{self.url}/jobs/{job_id}"

    def save_input(self, job_id: str, upload: Path, name: str, sidecar: dict[str, Any] | None) -> str:
        """Put a received upload (and its sidecar) under ``input/``, then remove the local copy; returns
        the input's URL for the job's row."""
        dest = self.key(job_id, "input", name)
        try:
            retrying(self.location(job_id), self.fs.put_file, str(upload), dest, seconds=_api_s())
            if sidecar is not None:
                body = (json.dumps(sidecar, indent=2) + "\n").encode()
                retrying(self.location(job_id), self.fs.pipe_file, dest.rsplit(".", 1)[0] + ".json", body,
                         seconds=_api_s())
        except Exception as e:  # noqa: BLE001 - the caller answers 507 (naming only the strerror), logs the rest
            raise OSError(errno.EIO, "object storage unavailable", explain(self.location(job_id), e)) from None
        upload.unlink(missing_ok=True)
        return self.fs.unstrip_protocol(dest)

    def input_exists(self, job: Job) -> bool:
        if not is_url(job.input_path):  # queued by `submit`: a local path
            return job.resolve_input(self.data_dir).exists()
        try:
            return bool(retrying(job.input_path, self.fs.exists, self._strip(job.input_path), seconds=_api_s()))
        except Exception as e:  # noqa: BLE001
            raise _fault(self.location(job.id), e) from None

    def remove_job(self, job_id: str) -> None:
        """Delete the job's objects (and any local files of it); best effort, as ``rmtree`` is on disk."""
        shutil.rmtree(JobPaths(self.data_dir, job_id).root, ignore_errors=True)
        self._rm(self.key(job_id))

    def _rm(self, path: str) -> None:
        try:
            retrying(self.fs.unstrip_protocol(path), self.fs.rm, path, True, seconds=_api_s())
        except FileNotFoundError:
            pass
        except Exception as e:  # noqa: BLE001 - garbage at worst
            log.warning("could not remove %s: %s", self.fs.unstrip_protocol(path), explain(self.url, e))

    def _strip(self, url: str) -> str:
        return type(self.fs)._strip_protocol(url)

    def result(self, job: Job) -> "ObjectResult":
        n = job.result_attempt
        return ObjectResult(self, None if n is None else self.key(job.id, "attempts", str(n)), job.video_id)

    def attempt(self, job: Job) -> "ObjectAttempt":
        return ObjectAttempt(self, job)


class ObjectResult:
    """The published attempt's prefix (``None``: the row names none, so every file is missing)."""

    def __init__(self, storage: ObjectStorage, prefix: str | None, video_id: str):
        self.s, self.prefix, self.video_id = storage, prefix, video_id

    def file(self, rel: str) -> ObjectRef | None:
        if self.prefix is None:
            return None
        path = f"{self.prefix}/{rel}"
        try:
            info = retrying(self.s.fs.unstrip_protocol(path), self.s.fs.info, path, seconds=_api_s())
        except FileNotFoundError:
            return None
        except Exception as e:  # noqa: BLE001
            raise _fault(self.s.fs.unstrip_protocol(path), e) from None
        if info.get("type") != "file":
            return None
        modified = info.get("LastModified")
        return ObjectRef(self.s.fs, path, int(info["size"]), modified.timestamp() if modified else 0.0)

    def names(self, key: str) -> list[str]:
        if self.prefix is None:
            return []
        try:
            listed = self.s.fs.ls(f"{self.prefix}/{self.video_id}", detail=False)
        except FileNotFoundError:
            return []
        names = (p.rsplit("/", 1)[-1] for p in listed)
        return sorted(n for n in names if n.startswith(f"{key}."))

    def manifest(self) -> dict | None:
        ref = self.file(f"{self.video_id}/{MANIFEST}")
        if ref is None:
            return None
        try:
            return json.loads(self.s.fs.cat_file(ref.path))
        except (OSError, ValueError):
            return None

    @contextmanager
    def local_folder(self) -> Iterator[Path]:
        """A local copy of the video folder for the report (removed afterwards); FileNotFoundError when
        the result is gone."""
        if self.prefix is None:
            raise FileNotFoundError(self.video_id)
        with tempfile.TemporaryDirectory(prefix="tf-report-") as tmp:
            folder = Path(tmp) / self.video_id
            try:
                fetch(self.s.fs, f"{self.prefix}/{self.video_id}", folder)
            except FileNotFoundError:
                raise
            except Exception as e:  # noqa: BLE001
                raise _fault(self.s.fs.unstrip_protocol(self.prefix), e) from None
            yield folder


class ObjectAttempt:
    """One attempt: a local scratch folder, uploaded to ``attempts/<n>/`` before the row is marked."""

    def __init__(self, storage: ObjectStorage, job: Job):
        self.s, self.job = storage, job
        self.n = job.claims or job.attempts  # numbered by claim, never reused, as on disk
        self.scratch_root = storage.data_dir / "scratch" / job.id
        self.scratch = self.scratch_root / str(self.n)
        self.work = self.scratch / "attempt"
        self.prefix = storage.key(job.id, "attempts", str(self.n))
        self.remote_input = is_url(job.input_path)
        self.input_path = (self.scratch / "input" / job.input_name if self.remote_input
                           else job.resolve_input(storage.data_dir))
        self.where = f"{storage.location(job.id)}/attempts/{self.n}"

    def prepare(self) -> None:
        """The work folder, and the input (with its sidecar) downloaded beside it."""
        make_attempt_dir(self.work)
        if not self.remote_input:
            return
        from traceforge.io.errors import InputError

        remote = self.s._strip(self.job.input_path).rsplit("/", 1)[0]
        try:
            retrying(self.where, fetch, self.s.fs, remote, self.input_path.parent)
        except FileNotFoundError:
            pass  # the input is gone: a bad input (below), not an outage
        except Exception as e:  # noqa: BLE001
            raise _fault(self.s.location(self.job.id), e) from None
        if not self.input_path.is_file():
            raise InputError(self.job.input_name, "the uploaded file is gone from storage; submit it again")

    def stage(self) -> dict[str, Any]:
        """Check the finished folder, upload it (manifest and result info last); returns the row's
        ``result_attempt``, which publishes it when the store commits."""
        verify_attempt(self.work, self.job.video_id)
        files = sorted(p.relative_to(self.work).as_posix() for p in self.work.rglob("*") if p.is_file())
        last = [f"{self.job.video_id}/{MANIFEST}", RESULT_INFO]
        first = [f for f in files if f not in last]
        fs = self.s.fs
        try:
            retrying(self.where, fs.put, [str(self.work / f) for f in first], [f"{self.prefix}/{f}" for f in first])
            for f in last:
                retrying(self.where, fs.put_file, str(self.work / f), f"{self.prefix}/{f}")
        except Exception as e:  # noqa: BLE001
            raise _fault(self.where, e) from None
        log.info("job %s: attempt %d uploaded (%d files) to %s", self.job.id, self.n, len(files), self.where)
        return {"result_attempt": self.n}

    def publish(self) -> None:
        """Nothing to move: the row's ``result_attempt``, written in the same transaction, publishes."""

    def abandon(self) -> None:
        shutil.rmtree(self.scratch, ignore_errors=True)

    def clean_up(self, outcome: str, current: Callable[[], Job | None | bool]) -> None:
        """Remove the scratch folder; the attempt's prefix unless it is the published one; once this
        attempt ended the job, older attempts' prefixes and scratch folders (dead attempts); everything
        of a job deleted while it ran. A lost attempt touches only its own files."""
        shutil.rmtree(self.scratch, ignore_errors=True)
        if outcome in ("succeeded", "failed"):
            self._rm_attempts(self.n if outcome == "succeeded" else self.n + 1)
            remove_older(self.scratch_root, self.n)
            return
        now = current() if outcome == "lost" else False
        if now is None:  # deleted while we ran: leave nothing behind
            shutil.rmtree(self.scratch_root, ignore_errors=True)
            self.s._rm(self.s.key(self.job.id))
        elif not (outcome == "lost" and (now is False or (now.status == SUCCEEDED and now.result_attempt == self.n))):
            self.s._rm(self.prefix)  # never the published prefix (a success whose commit raised after all)

    def _rm_attempts(self, below: int) -> None:
        try:
            listed = self.s.fs.ls(self.s.key(self.job.id, "attempts"), detail=False)
        except FileNotFoundError:
            return
        except Exception as e:  # noqa: BLE001 - garbage at worst
            log.warning("could not list %s's attempts: %s", self.s.location(self.job.id), explain(self.s.url, e))
            return
        for p in listed:
            name = p.rstrip("/").rsplit("/", 1)[-1]
            if name.isdigit() and int(name) < below:
                self.s._rm(p)


__all__ = ["ObjectAttempt", "ObjectRef", "ObjectResult", "ObjectStorage", "StoreUnavailable"]
