"""Attempt folders are numbered by claim across retries, and a torn attempt is never published.

Run over both stores (SQLite and PostgreSQL): the claim number comes from the store's own audit trail,
and the publish check runs inside ``succeed``'s transaction, which must roll back when it fails.
"""

from __future__ import annotations

import json
import tarfile

import numpy as np
import pytest

from traceforge.workers.jobs import QUEUED, RUNNING, WorkerInfo
from traceforge.schema import CHUNK_FILES, TRIPLET_FILES
from traceforge.workers.layout import JobPaths, TornAttempt, finish_attempt, publish, verify_attempt

W = WorkerInfo("w", "h", 1)


def test_claim_numbers_keep_counting_across_retries(store, new_job):
    job = store.create_job(new_job())[0]
    seen = []
    for _ in range(3):
        got = store.claim(W, 30)
        assert got.id == job.id
        seen.append((got.attempts, got.claims))
        store.cancel(job.id)
        store.retry(job.id)
    # :retry resets the attempt count (the user's budget) but never the folder number.
    assert seen == [(1, 1), (1, 2), (1, 3)]


def _attempt(tmp_path, video_id: str = "clip", n_chunks: int = 2):
    """A small but complete attempt folder, as the pipeline leaves it (contract v3: two triplets per
    chunk, the chunk's raw arrays and an extra on its first), made publishable."""
    work = tmp_path / "attempts" / "1"
    folder = work / video_id
    folder.mkdir(parents=True)
    chunks, triplets = [], []
    for k in range(n_chunks):
        keys = [f"{video_id}-{k:04d}-{f:06d}" for f in (16 * k, 16 * k + 5)]
        for key in keys:
            for f in (*TRIPLET_FILES, *CHUNK_FILES, "start.jpg") if key == keys[0] else TRIPLET_FILES:
                path = folder / f"{key}.{f}"
                if f == "trace.npy":
                    np.save(path, np.zeros((400, 32, 3), np.float32))
                else:
                    path.write_bytes(f"{key} {f}".encode())
            triplets.append({"key": key, "chunk": k, "ref_frame": int(key[-6:]), "frames": [int(key[-6:]), 16 * k + 16],
                             "mode": "3d", "reason": None})
        chunks.append({"chunk": k, "frames": [16 * k, 16 * k + 16], "mode": "3d", "reason": None, "triplets": keys})
    manifest = {"video_id": video_id, "status": "done", "n_chunks": n_chunks, "chunks": chunks,
                "n_triplets": len(triplets), "triplets": triplets}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    finish_attempt(work, "job", 1, video_id, manifest)
    return work, folder


def test_whole_attempt_passes_and_publishes(tmp_path):
    work, _ = _attempt(tmp_path)
    verify_attempt(work, "clip")
    publish(work, tmp_path / "result", "clip")
    with tarfile.open(tmp_path / "result" / "archive.tar") as tar:
        assert len(tar.getnames()) == 2 * (2 * len(TRIPLET_FILES) + len(CHUNK_FILES) + 1) + 1


@pytest.mark.parametrize("tear,needle", [
    ("before_archive", "triplet clip-0000-000000 lacks trace.npy"),
    ("later_triplet", "triplet clip-0001-000021 lacks json"),
    ("chunk_raw", "triplet clip-0001-000016 lacks chunk_raw.npz"),
    ("manifest_disagrees", "chunks and triplets disagree"),
    ("after_archive", "archive and files disagree on clip-0000-000000.start.jpg"),
    ("archive_cut", "archive's size differs"),
])
def test_torn_attempt_is_refused(tmp_path, tear, needle):
    work, folder = _attempt(tmp_path)
    if tear in ("before_archive", "later_triplet", "chunk_raw", "manifest_disagrees"):
        manifest = json.loads((folder / "manifest.json").read_text())
        if tear == "before_archive":
            (folder / "clip-0000-000000.trace.npy").unlink()
        elif tear == "later_triplet":
            (folder / "clip-0001-000021.json").unlink()
        elif tear == "chunk_raw":  # a chunk's own file, on its first triplet only
            (folder / "clip-0001-000016.chunk_raw.npz").unlink()
        else:
            manifest["triplets"].pop()
            (folder / "manifest.json").write_text(json.dumps(manifest))
        finish_attempt(work, "job", 1, "clip", manifest)  # the archive is rebuilt as the folder is now
    elif tear == "after_archive":
        (folder / "clip-0000-000000.start.jpg").unlink()  # an optional file: only the archive tells
    else:
        with open(work / "archive.tar", "r+b") as f:
            f.truncate(1024)
    with pytest.raises(TornAttempt, match=needle):
        publish(work, tmp_path / "result", "clip")
    assert not (tmp_path / "result").exists() and work.exists()


def test_a_failed_publish_check_rolls_the_success_back(store, new_job, tmp_path):
    """``succeed`` runs the check under the row lock; a torn folder leaves the job running under the same
    lease (the worker then records a retryable failure), with nothing published."""
    job = store.create_job(new_job())[0]
    claimed = store.claim(W, 30)
    work, folder = _attempt(tmp_path)
    (folder / "clip-0001-000016.json").unlink()
    paths = JobPaths(tmp_path, job.id)
    with pytest.raises(TornAttempt):
        store.succeed(job.id, claimed.lease_token, {"chunks": 2}, lambda: publish(work, paths.result, "clip"))
    now = store.get_job(job.id)
    assert now.status == RUNNING and now.lease_token == claimed.lease_token and not paths.result.exists()
    assert store.fail(job.id, claimed.lease_token, "attempt is incomplete", retry=True, backoff_s=0) == QUEUED
