"""A signed-in user cannot make the workers reveal or use the server's secrets (issue 11, critical).

A job's ``options.config`` may set only the allow-listed pipeline parameters
(:mod:`traceforge.job_config`); endpoints, variable names, paths, resource limits and the contract's
shape are the operator's. Each probe runs against the real ``serve`` with real workers, and a loopback
listener records whatever a worker sends: it must receive nothing. Jobs that reach the queue without
the API's check (an older server) are refused by the worker, and what users get back never shows a
secret, the operator's endpoint or a server path.
"""

from __future__ import annotations

import io
import json
import sys
import tarfile
import time
import uuid
from pathlib import Path

import pytest
from svc_helpers import TOKENS, Server, check_archive, upload, wait_job

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "instructions"))
from vlm_standin import FakeVLMServer  # noqa: E402

SECRET_KEY = "sk-operator-secret-5f3a9c"


@pytest.fixture
def listener():
    """A loopback HTTP listener posing as a model server; records every request it gets."""
    with FakeVLMServer(model="m", api_key=None) as srv:
        yield srv


def _hostile(url: str) -> list[tuple[dict, str]]:
    """(options.config, what the 422 must name)."""
    return [
        ({"instructions": {"base_url": url, "model": "m", "api_key_env": "TRACEFORGE_API_TOKENS"}},
         "config.instructions"),
        ({"instructions": {"api_key_env": "TRACEFORGE_DB"}}, "config.instructions"),
        ({"learned": {"vggt_weights": "/etc/passwd"}}, "config.learned"),
        ({"colmap": {"max_tracks": 10 ** 9}}, "config.colmap.max_tracks"),
        ({"colmap": {"stereo_planes": 100000}}, "config.colmap.stereo_planes"),
        ({"track": {"grid": 8}}, "config.track.grid"),
        ({"retime": {"steps": 4}}, "config.retime.steps"),
        ({"pose": "vggt"}, "config.pose"),
        ({"color_topic": "/x"}, "config.color_topic"),
        ({"chunk": {"window": True}}, "config.chunk.window"),
        ({"chunk": {"window": 10 ** 12}}, "config.chunk.window"),
        ({"chunk": {"method": "everything"}}, "config.chunk.method"),
        ({"camera": {"ransac_px": "2"}}, "config.camera.ransac_px"),
    ]


def test_job_config_outside_the_allow_list_is_422_and_reaches_no_one(server, alice, clips, listener):
    before = len(alice.get("/v1/jobs", params={"page_size": 200}).json()["jobs"])
    for config, key in _hostile(listener.url):
        r = upload(alice, clips["clip"], {"config": config})
        assert r.status_code == 422, (config, r.status_code, r.text)
        assert key in r.text, (key, r.text)
        assert TOKENS["alice"] not in r.text and TOKENS["bob"] not in r.text
    # Allowed settings still work: chunking, thresholds, retiming, previews.
    ok = upload(alice, clips["clip"], {"config": {"chunk": {"method": "fixed", "window": 16},
                                                  "track": {"fb_max_px": 1.5}, "retime": {"mode": "interval"},
                                                  "output": {"previews": False}}})
    assert ok.status_code == 202, ok.text
    job = wait_job(alice, ok.json()["id"], timeout=90)
    assert job["status"] == "succeeded", job
    jobs = alice.get("/v1/jobs", params={"page_size": 200}).json()["jobs"]
    assert len(jobs) == before + 1  # no refused upload left a job behind
    time.sleep(0.5)
    assert listener.requests == [], [r.path for r in listener.requests]


def test_a_queued_job_with_operator_settings_is_refused_by_the_worker(server, alice, clips, listener):
    """A job stored without the API's check (an older server, a hand-written row): the worker fails it
    at once, naming the key, and calls nothing."""
    from traceforge.workers.jobs import NewJob
    from traceforge.workers.stores import open_store

    store = open_store(server.data, None)
    try:
        hostile = {"config": {"instructions": {"base_url": listener.url, "model": "m",
                                               "api_key_env": "TRACEFORGE_API_TOKENS"}}}
        job, _ = store.create_job(NewJob(id=uuid.uuid4().hex, owner="alice", input_path=str(clips["clip"]),
                                         input_name="clip.mp4", input_bytes=clips["clip"].stat().st_size,
                                         video_id="clip", options=hostile, uploaded=False))
    finally:
        store.close()
    done = wait_job(alice, job.id, timeout=60)
    assert done["status"] == "failed" and done["attempts"] == 1, done
    assert "options.config.instructions" in done["error"] and "not settable" in done["error"], done["error"]
    kinds = [e["kind"] for e in alice.get(f"/v1/jobs/{job.id}/events").json()["events"]]
    assert kinds == ["created", "claimed", "failed"], kinds
    time.sleep(0.5)
    assert listener.requests == []


@pytest.fixture
def operator_server(tmp_path, clips, monkeypatch):
    """The operator configured a model endpoint and a key; users must never see either."""
    vlm = FakeVLMServer(api_key=SECRET_KEY).__enter__()
    cfg = tmp_path / "operator.json"
    cfg.write_text(json.dumps({"chunk": {"method": "fixed", "window": 16},
                               "instructions": {"base_url": vlm.url, "model": vlm.model}}))
    monkeypatch.setenv("TRACEFORGE_VLM_API_KEY", SECRET_KEY)
    srv = Server(tmp_path / "data", cfg, workers=1)
    yield srv, vlm
    srv.stop()
    vlm.__exit__(None, None, None)


def test_outputs_show_no_secret_endpoint_or_server_path(operator_server, clips):
    srv, vlm = operator_server
    with srv.client("alice") as c:
        r = upload(c, clips["clip"], {"instruction": "push the box", "intrinsics": {"fx": 150, "fy": 150,
                                                                                   "cx": 80, "cy": 60}})
        assert r.status_code == 202, r.text
        job = wait_job(c, r.json()["id"], timeout=90)
        assert job["status"] == "succeeded", job
        archive = c.get(f"/v1/jobs/{job['id']}/archive").content
        texts = [c.get(f"/v1/jobs/{job['id']}").text, c.get(f"/v1/jobs/{job['id']}/events").text,
                 c.get(f"/v1/jobs/{job['id']}/manifest").text]
    manifest = check_archive(archive, "clip")
    assert vlm.problems == [] and len(vlm.requests) == manifest["n_chunks"]  # the operator's model was used
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        jsons = {m.name: tar.extractfile(m).read().decode() for m in tar.getmembers() if m.name.endswith(".json")}
    texts += list(jsons.values())
    host = vlm.url.split("//")[1].split("/")[0]
    for text in texts:
        for secret in (SECRET_KEY, host, str(srv.data), str(srv.data.resolve()), *TOKENS.values()):
            assert secret not in text, (secret, text[:300])
    assert manifest["source"] == "clip.mp4" and manifest["source_extra"]["sidecar"] == "clip.json"
    assert manifest["config"]["instructions"]["base_url"] == "(set by the server)"
    chunks = [json.loads(t) for n, t in jsons.items() if not n.endswith("manifest.json")]
    assert len(chunks) == manifest["n_triplets"]  # one JSON per triplet
    for chunk in chunks:
        assert chunk["source"] == "clip.mp4"
        assert {i["style"] for i in chunk["instructions"]} >= {"human", "imperative"}, chunk["instructions"]
