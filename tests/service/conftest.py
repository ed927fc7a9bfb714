"""Fixtures for the service tests: a real ``serve`` subprocess (uvicorn + worker processes) on a free
loopback port, clients for two owners, small synthetic clips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from svc_helpers import Server, upload, wait_job


@pytest.fixture(scope="session")
def clips(tmp_path_factory) -> dict[str, Path]:
    """160x120 mp4s ``clip`` (32 frames: 2 chunks), ``medium`` (64: 4), ``long`` (160: 10); ``cfg`` a fast
    config (fixed 16-frame chunks); ``cfg_one`` the same with one triplet per chunk (query stride 0),
    for the tests of the queue under crashes and races, where only the job's life matters."""
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    d = tmp_path_factory.mktemp("service_clips")
    seq = render(SceneSpec(width=160, height=120, n_frames=160, camera="orbit", object_motion=[(4, 60), (80, 140)],
                           seed=5))
    out = {"clip": write_video(d / "clip.mp4", seq.rgb[:32], seq.fps),
           "medium": write_video(d / "medium.mp4", seq.rgb[:64], seq.fps),
           "long": write_video(d / "long.mp4", seq.rgb, seq.fps),
           "cfg": d / "fast.json"}
    out["cfg"].write_text(json.dumps({"chunk": {"method": "fixed", "window": 16}}))
    out["cfg_one"] = d / "fast_one.json"
    out["cfg_one"].write_text(json.dumps({"chunk": {"method": "fixed", "window": 16, "query_stride": 0}}))
    return out


@pytest.fixture(scope="session")
def server(tmp_path_factory, clips):
    """One server for the API, bad-input and load tests: 2 workers, 3 s lease, 1 s heartbeat."""
    srv = Server(tmp_path_factory.mktemp("svc") / "data", clips["cfg"])
    yield srv
    srv.stop()


@pytest.fixture
def alice(server):
    with server.client("alice") as c:
        yield c


@pytest.fixture
def bob(server):
    with server.client("bob") as c:
        yield c


@pytest.fixture(scope="session")
def done_job(server, clips) -> dict:
    """A succeeded job of alice's (the 2-chunk clip) on the shared server."""
    with server.client("alice") as c:
        job = wait_job(c, upload(c, clips["clip"]).json()["id"])
    assert job["status"] == "succeeded", job
    return job
