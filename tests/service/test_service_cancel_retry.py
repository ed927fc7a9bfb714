"""Cancel, then retry at once, while a worker is mid-job (issue 11, high): the canceled worker keeps to
its own attempt folder, the retried job runs in a fresh one, and a ``succeeded`` job's archive always
agrees with its manifest. Also: a job whose folder cannot be written fails at once, naming why."""

from __future__ import annotations

import io
import tarfile
import time
import uuid

import pytest
from svc_helpers import Server, check_archive, upload, wait_job

TRIALS, BUDGET_S = 3, 150


@pytest.fixture
def busy_server(tmp_path, clips):
    srv = Server(tmp_path / "data", clips["cfg_one"], workers=2, lease_s=3.0, heartbeat_s=1.0)
    yield srv
    srv.stop()


def _wait_running(c, job_id: str, min_progress: float, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = c.get(f"/v1/jobs/{job_id}").json()
        if job["status"] == "running" and job["progress"] > min_progress or job["status"] != "queued" and \
                job["status"] != "running":
            return job
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} never ran past {min_progress}")


def test_cancel_then_retry_never_publishes_a_torn_archive(busy_server, clips):
    srv = busy_server
    raced = 0
    start = time.monotonic()
    with srv.client("alice") as c:
        for _ in range(TRIALS):
            if time.monotonic() - start > BUDGET_S:
                break
            job_id = upload(c, clips["long"]).json()["id"]
            job = _wait_running(c, job_id, 0.1)
            if job["status"] == "running":
                assert c.post(f"/v1/jobs/{job_id}:cancel").status_code == 200
                r = c.post(f"/v1/jobs/{job_id}:retry")
                assert r.status_code == 202, r.text
                raced += 1
            done = wait_job(c, job_id, timeout=120)
            assert done["status"] == "succeeded", done
            archive = c.get(f"/v1/jobs/{job_id}/archive").content
            manifest = check_archive(archive, done["video_id"])  # every chunk's files are in the archive
            with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
                names = set(tar.getnames())
            for k, chunk in enumerate(manifest["chunks"]):
                chunk = dict(chunk, key=chunk["triplets"][0])  # the chunk route serves its first triplet
                for field in ("rgb.jpg", "trace.npy", "valid.npy", "chunk_raw.npz", "json"):
                    assert f"{done['video_id']}/{chunk['key']}.{field}" in names
                assert c.get(f"/v1/jobs/{job_id}/chunks/{k}/trace.npy").status_code == 200
            events = c.get(f"/v1/jobs/{job_id}/events").json()["events"]
            assert not [e for e in events if e["kind"] in ("failed", "retry_scheduled")], events
            # Attempt folders: the published one became result/, the canceled one is removed by its worker.
            attempts = srv.data / "jobs" / job_id / "attempts"
            deadline = time.monotonic() + 20
            while attempts.exists() and any(attempts.iterdir()) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not attempts.exists() or not any(attempts.iterdir()), list(attempts.iterdir())
    assert raced >= 2, f"only {raced} of {TRIALS} trials caught the job running"


def test_unwritable_job_folder_fails_at_once_and_the_worker_lives(busy_server, clips):
    """``attempts`` is a plain file, so no attempt folder can be made (as on a read-only or full disk):
    the job fails on its first claim with the reason, and the same workers go on to run the next job."""
    from traceforge.workers.jobs import NewJob
    from traceforge.workers.stores import open_store

    srv = busy_server
    job_id = uuid.uuid4().hex
    root = srv.data / "jobs" / job_id
    root.mkdir(parents=True)
    (root / "attempts").write_text("not a folder")
    store = open_store(srv.data, None)
    try:
        store.create_job(NewJob(id=job_id, owner="alice", input_path=str(clips["clip"]), input_name="clip.mp4",
                                input_bytes=clips["clip"].stat().st_size, video_id="clip", uploaded=False))
    finally:
        store.close()
    with srv.client("alice") as c:
        done = wait_job(c, job_id, timeout=30)
        assert done["status"] == "failed" and done["attempts"] == 1, done
        assert "cannot create the job's work folder" in done["error"], done["error"]
        assert str(srv.data) not in done["error"]
        kinds = [e["kind"] for e in c.get(f"/v1/jobs/{job_id}/events").json()["events"]]
        assert kinds == ["created", "claimed", "failed"], kinds
        ok = upload(c, clips["clip"]).json()["id"]
        assert wait_job(c, ok, timeout=60)["status"] == "succeeded"
    assert "restarting" not in srv.tail(400).lower()
