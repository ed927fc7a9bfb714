"""Where a job's input and published result live, behind one small interface the API and the workers use.

- :class:`LocalStorage` (the default): the data folder of :mod:`traceforge.workers.layout`; an attempt
  is published by renaming its folder to ``result/`` inside the store transaction that checks the lease.
- :class:`traceforge.workers.objstore.ObjectStorage` (``--store s3://bucket/prefix``): inputs and
  attempts in object storage; the job's row names the published attempt (see that module).

:func:`open_storage` picks one. The API asks it to keep an upload (:meth:`save_input`), whether a
job's input is still there (``:retry``), for a succeeded job's files (:meth:`result`) and to delete a
job's files; a worker asks it for an :class:`Attempt` of a claimed job: where the pipeline writes,
where the input is on this machine, how the attempt is published and cleaned up. Both implementations
satisfy the protocols :class:`JobFiles`, :class:`Result` and :class:`Attempt`.
"""

from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, ContextManager, Iterator, Protocol

from .jobs import Job
from .layout import ARCHIVE, AttemptDirError, JobPaths, make_attempt_dir, publish, remove_older


class Result(Protocol):
    """A succeeded job's published files, as the file routes read them."""

    def file(self, rel: str) -> Any:
        """``rel`` (``archive.tar``, ``<video_id>/<name>``) for ``send_file``, or None when missing."""

    def names(self, key: str) -> list[str]: ...

    def manifest(self) -> dict | None: ...

    def local_folder(self) -> ContextManager[Path]: ...


class Attempt(Protocol):
    """One claimed attempt, as a worker runs it: ``prepare``, the pipeline into ``work``, ``stage``
    (its fields go into the success), ``publish`` under the row lock, ``clean_up``."""

    work: Path
    input_path: Path

    def prepare(self) -> None: ...

    def stage(self) -> dict[str, Any]: ...

    def publish(self) -> None: ...

    def abandon(self) -> None: ...

    def clean_up(self, outcome: str, current: Callable[[], Job | None | bool]) -> None: ...


class JobFiles(Protocol):
    """Where jobs' inputs and results live (:func:`open_storage`)."""

    def check(self) -> None: ...

    def location(self, job_id: str) -> str: ...

    def save_input(self, job_id: str, upload: Path, name: str, sidecar: dict[str, Any] | None) -> str: ...

    def input_exists(self, job: Job) -> bool: ...

    def remove_job(self, job_id: str) -> None: ...

    def result(self, job: Job) -> Result: ...

    def attempt(self, job: Job) -> Attempt: ...


def open_storage(data_dir: Path | str, store_url: str | None = None) -> JobFiles:
    """:class:`LocalStorage` under ``data_dir``, or object storage at ``store_url`` (scratch files
    of the workers still go under ``data_dir``)."""
    if store_url:
        from .objstore import ObjectStorage

        return ObjectStorage(store_url, Path(data_dir))
    return LocalStorage(Path(data_dir))


class LocalResult:
    """A published result in ``DATA/jobs/<id>/result/``."""

    def __init__(self, paths: JobPaths, video_id: str):
        self.root, self.folder = paths.result, paths.video_dir(video_id)

    def file(self, rel: str) -> Path | None:
        """The file ``rel`` (``archive.tar``, ``<video_id>/<name>``) when it is there: a path (not a
        symbolic link out of its folder), for :func:`traceforge.service.filesend.send_file`."""
        path = self.root / rel
        if not path.is_file() or path.resolve().parent != path.parent.resolve():
            return None
        return path

    def names(self, key: str) -> list[str]:
        """The video folder's file names that start with ``key.``."""
        return sorted(p.name for p in self.folder.glob(f"{key}.*"))

    def manifest(self) -> dict | None:
        from traceforge.schema import read_manifest

        return read_manifest(self.folder)

    @contextmanager
    def local_folder(self) -> Iterator[Path]:
        """The video folder on this machine (for the report)."""
        yield self.folder


class LocalStorage:
    """The data folder of :mod:`traceforge.workers.layout` (today's behaviour)."""

    def __init__(self, data_dir: Path):
        self.data_dir = data_dir

    def __str__(self) -> str:
        return str(self.data_dir)

    def check(self) -> None:
        """Nothing to check: a folder that cannot be written is reported where it is written."""

    def location(self, job_id: str) -> str:
        return str(JobPaths(self.data_dir, job_id).root)

    def save_input(self, job_id: str, upload: Path, name: str, sidecar: dict[str, Any] | None) -> str:
        """Move a received upload (and write its sidecar) into the job; returns the row's ``input_path``.
        Raises ``OSError`` (the caller removes what was left)."""
        paths = JobPaths(self.data_dir, job_id)
        dest = paths.input_dir / name
        paths.input_dir.mkdir(parents=True, exist_ok=True)
        os.replace(upload, dest)
        if sidecar is not None:
            dest.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
        return str(dest.relative_to(self.data_dir))

    def input_exists(self, job: Job) -> bool:
        return job.resolve_input(self.data_dir).exists()

    def remove_job(self, job_id: str) -> None:
        shutil.rmtree(JobPaths(self.data_dir, job_id).root, ignore_errors=True)

    def result(self, job: Job) -> LocalResult:
        return LocalResult(JobPaths(self.data_dir, job.id), job.video_id)

    def attempt(self, job: Job) -> "LocalAttempt":
        return LocalAttempt(self.data_dir, job)


class LocalAttempt:
    """One attempt in ``DATA/jobs/<id>/attempts/<n>/``, published by rename under the row lock."""

    def __init__(self, data_dir: Path, job: Job):
        self.job = job
        self.paths = JobPaths(data_dir, job.id)
        # Numbered by claim, never reused: a canceled worker may still be writing into an older folder.
        self.work = self.paths.attempt(job.claims or job.attempts)
        self.input_path = job.resolve_input(data_dir)

    def prepare(self) -> None:
        make_attempt_dir(self.work)

    def stage(self) -> dict[str, Any]:
        """Nothing to do before the store transaction (the folder is checked by :meth:`publish`);
        returns the fields the success adds to the job's row (none)."""
        return {}

    def publish(self) -> None:
        publish(self.work, self.paths.result, self.job.video_id)

    def abandon(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)

    def clean_up(self, outcome: str, current: Callable[[], Job | None | bool]) -> None:
        """Remove this attempt's folder and, once this attempt ended the job, those of older attempts.

        A worker that lost its job (canceled, deleted, re-claimed) touches only its own folder: a newer
        attempt may be running beside it. Older folders belong to dead attempts (killed workers,
        canceled ones), never to a newer one, whose number is higher. ``current()`` is the job's row
        now (None when deleted, False when the store cannot say).
        """
        shutil.rmtree(self.work, ignore_errors=True)  # already gone when published
        if outcome in ("succeeded", "failed"):
            remove_older(self.paths.attempts, self.job.claims)
        elif outcome == "lost" and current() is None:
            shutil.rmtree(self.paths.root, ignore_errors=True)  # deleted while we ran: leave nothing behind


__all__ = ["ARCHIVE", "Attempt", "AttemptDirError", "JobFiles", "LocalAttempt", "LocalResult", "LocalStorage",
           "Result", "make_attempt_dir", "open_storage"]
