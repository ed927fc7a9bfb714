"""Worker-side faults of issue 32 against a real ``serve``: a NUL in a job's text never kills a worker
(SQLite and PostgreSQL), frames too small to track and clips too short to chunk fail at once with a
message that says what is missing."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from svc_helpers import server_on_store, upload, wait_job


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def store_server(request, tmp_path_factory, clips):
    """One worker, on SQLite or a fresh PostgreSQL schema; yields ``(server, db_url)``."""
    with server_on_store(request.param, tmp_path_factory.mktemp(f"faults-{request.param}") / "data", clips["cfg"],
                         workers=1) as both:
        yield both


def _claimed_pid(client, job_id: str) -> str:
    ev = [e for e in client.get(f"/v1/jobs/{job_id}/events").json()["events"] if e["kind"] == "claimed"]
    return ev[-1]["detail"].rsplit(" pid ", 1)[1]


def test_nul_in_a_queued_jobs_topic_fails_it_once_and_the_worker_lives(store_server, clips):
    """A job queued before uploads refused control characters (or by another client of the store):
    its error names the topic with the NUL escaped, PostgreSQL stores it, and the same worker goes on."""
    from traceforge.synthetic.writers import write_mcap
    from traceforge.workers.jobs import NewJob
    from traceforge.workers.stores import open_store

    srv, url = store_server
    job_id = uuid.uuid4().hex
    rec = srv.data / "jobs" / job_id / "input" / "rec.mcap"
    rec.parent.mkdir(parents=True)
    rgb = np.full((6, 48, 64, 3), 90, np.uint8)
    write_mcap(rec, rgb, None, np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]), fps=10)
    store = open_store(srv.data, url)
    try:
        store.create_job(NewJob(id=job_id, owner="alice", input_path=str(rec.relative_to(srv.data)),
                                input_name="rec.mcap", input_bytes=rec.stat().st_size, video_id="rec",
                                options={"color_topic": "x\u0000y"}, max_attempts=3))
    finally:
        store.close()
    with srv.client("alice") as c:
        job = wait_job(c, job_id)
        assert job["status"] == "failed" and job["attempts"] == 1, job  # bad input: not "lost its worker"
        assert "x\\x00y" in job["error"] and "\u0000" not in job["error"], job["error"]
        assert job["error"].startswith("rec.mcap: colour topic"), job["error"]
        pid = _claimed_pid(c, job_id)
        ok = wait_job(c, upload(c, clips["clip"], {"config": {"chunk": {"query_stride": 0}}}).json()["id"])
        assert ok["status"] == "succeeded", ok
        assert _claimed_pid(c, ok["id"]) == pid, "the worker was replaced"
    assert "lost its worker" not in srv.tail(400) and srv.proc.poll() is None


def _ffv1(path, w: int, h: int, n: int = 8):
    """A lossless video of any size (H.264 needs even sizes)."""
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("ffv1", rate=10)
        s.width, s.height, s.pix_fmt = w, h, "yuv444p"
        for _ in range(n):
            for pk in s.encode(av.VideoFrame.from_ndarray(np.full((h, w, 3), 100, np.uint8), format="rgb24")):
                c.mux(pk)
        for pk in s.encode():
            c.mux(pk)
    return path


@pytest.mark.parametrize("name,size", [("tiny.mp4", (2, 2)), ("dot.mkv", (1, 1)), ("strip.mov", (640, 8)),
                                       ("small.mkv", (20, 20))])
def test_frames_too_small_fail_at_once(alice, tmp_path, name, size):
    """20x20 used to reach the tracker and fail there with OpenCV's text, three times (transient)."""
    from traceforge.synthetic.writers import write_video

    w, h = size
    path = tmp_path / name
    if w % 2 == 0 and h % 2 == 0:
        write_video(path, np.full((8, h, w, 3), 100, np.uint8), 10)
    else:
        _ffv1(path, w, h)
    job = wait_job(alice, upload(alice, path).json()["id"])
    assert job["status"] == "failed" and job["attempts"] == 1, job
    assert job["error"] == f"{name}: frame too small ({w}x{h}; needs at least 24x24)", job["error"]


def test_too_short_says_what_a_chunk_needs(alice, tmp_path, clips):
    """The server's chunks need chunk.min_frames (8) frames; 3 decoded is what is short of it."""
    from traceforge.synthetic.writers import write_video

    path = write_video(tmp_path / "three.mp4", np.full((3, 64, 64, 3), 100, np.uint8), 10)
    job = wait_job(alice, upload(alice, path).json()["id"])
    assert job["status"] == "failed" and job["attempts"] == 1, job
    assert "too short to make a chunk (3 frames decoded, a chunk needs at least 8: chunk.min_frames)" in job["error"]
