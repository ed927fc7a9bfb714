"""The API end to end against a real server with real workers: upload, progress, archive, files."""

from __future__ import annotations

import json
import tarfile
import time
from io import BytesIO

import numpy as np
from svc_helpers import check_archive, upload, wait_job


def test_upload_process_download(server, alice, clips):
    opts = {"instruction": "push the box", "intrinsics": {"fx": 140.0, "fy": 140.0, "cx": 80.0, "cy": 60.0},
            "tracker": "lk"}
    r = upload(alice, clips["clip"], opts)
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and job["input"] == {"name": "clip.mp4", "bytes": clips["clip"].stat().st_size}
    done = wait_job(alice, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"] == 1.0 and done["chunks"] == 2 and done["chunks_3d"] + done["chunks_2d"] == 2
    assert done["attempts"] == 1 and done["worker"] is None and done["finished_at"] >= done["started_at"]

    ar = alice.get(f"/v1/jobs/{job['id']}/archive")
    assert ar.status_code == 200 and ar.headers["content-type"] == "application/x-tar"
    assert int(ar.headers["content-length"]) == len(ar.content)
    manifest = check_archive(ar.content, "clip")
    assert manifest["n_chunks"] == 2 and done["triplets"] == manifest["n_triplets"] > 2
    assert done["triplets_3d"] + done["triplets_2d"] == done["triplets"]

    # Sidecar options reached the pipeline: the instruction and the intrinsics are in the chunk metadata.
    meta = alice.get(f"/v1/jobs/{job['id']}/chunks/0/json").json()
    assert any(i.get("text") == "push the box" for i in meta["instructions"])
    assert meta["tracker"] == "lk"
    jpg = alice.get(f"/v1/jobs/{job['id']}/chunks/1/rgb.jpg")
    assert jpg.status_code == 200 and jpg.headers["content-type"] == "image/jpeg" and jpg.content[:2] == b"\xff\xd8"
    trace = np.load(BytesIO(alice.get(f"/v1/jobs/{job['id']}/chunks/0/trace.npy").content))
    assert trace.shape[1] == meta["steps"]
    m = alice.get(f"/v1/jobs/{job['id']}/manifest").json()
    assert [c["triplets"][0] for c in m["chunks"]] == [f"clip-{k:04d}-{c['frames'][0]:06d}" for k, c in enumerate(m["chunks"])]
    # the chunk route serves the chunk's first triplet; the triplet route any triplet the manifest lists
    assert meta["ref_frame"] == m["chunks"][0]["frames"][0] and meta["query"] == 0
    last = m["triplets"][-1]
    tm = alice.get(f"/v1/jobs/{job['id']}/triplets/{last['key']}/json").json()
    assert tm["ref_frame"] == last["ref_frame"] and tm["frames"] == last["frames"]
    assert alice.get(f"/v1/jobs/{job['id']}/triplets/{last['key']}/rgb.jpg").content[:2] == b"\xff\xd8"
    assert alice.get(f"/v1/jobs/{job['id']}/triplets/clip-9999-000000/json").status_code == 404
    assert alice.get(f"/v1/jobs/{job['id']}/triplets/{last['key']}/a..b").status_code == 400

    # Range requests on the archive are consistent with the full download.
    size = len(ar.content)
    part = alice.get(f"/v1/jobs/{job['id']}/archive", headers={"Range": "bytes=100-1123"})
    assert part.status_code == 206 and part.content == ar.content[100:1124]
    assert part.headers["content-range"] == f"bytes 100-1123/{size}"
    tail = alice.get(f"/v1/jobs/{job['id']}/archive", headers={"Range": "bytes=-512"})
    assert tail.status_code == 206 and tail.content == ar.content[-512:]
    head = alice.head(f"/v1/jobs/{job['id']}/archive")
    assert head.status_code == 200 and int(head.headers["content-length"]) == size
    with tarfile.open(fileobj=BytesIO(ar.content)) as tar:  # a plain tar reader agrees
        assert tar.getnames()[-1] == "clip/manifest.json"


def test_progress_and_worker_while_running(alice, clips):
    job = upload(alice, clips["long"]).json()
    running = wait_job(alice, job["id"], until=("running", "succeeded", "failed"))
    assert running["status"] == "running", running
    w = running["worker"]
    assert w and w["pid"] > 0 and w["host"] and w["id"].startswith("w-")
    seen = []
    while True:
        j = alice.get(f"/v1/jobs/{job['id']}").json()
        seen.append(j["progress"])
        if j["status"] != "running":
            break
        time.sleep(0.1)
    assert j["status"] == "succeeded" and j["chunks"] == 10
    mid = [p for p in seen if 0 < p < 1]
    assert mid and mid == sorted(mid), f"progress should rise through (0, 1): {seen}"


def test_list_pagination_and_filter(alice, bob, clips):
    ids = [upload(bob, clips["clip"]).json()["id"] for _ in range(5)]
    got, token = [], None
    while True:
        params = {"page_size": 2, **({"page_token": token} if token else {})}
        page = bob.get("/v1/jobs", params=params).json()
        assert len(page["jobs"]) <= 2
        got += [j["id"] for j in page["jobs"]]
        token = page["next_page_token"]
        if not token:
            break
    mine = [i for i in got if i in ids]
    assert mine == ids[::-1], "newest first, each once"
    for i in ids:
        wait_job(bob, i)
    ok = bob.get("/v1/jobs", params={"status": "succeeded", "page_size": 200}).json()["jobs"]
    assert set(ids) <= {j["id"] for j in ok} and all(j["status"] == "succeeded" for j in ok)
    assert not set(ids) & {j["id"] for j in alice.get("/v1/jobs", params={"page_size": 200}).json()["jobs"]}


def test_idempotency_key(alice, clips):
    h = {"Idempotency-Key": f"key-{time.time()}"}
    a = upload(alice, clips["clip"], {"tracker": "lk"}, headers=h)
    b = upload(alice, clips["clip"], {"tracker": "lk"}, headers=h)
    assert a.status_code == b.status_code == 202 and a.json()["id"] == b.json()["id"]
    assert b.headers.get("idempotent-replayed") == "true"
    c = upload(alice, clips["clip"], {"tracker": "lk", "instruction": "other"}, headers=h)
    assert c.status_code == 422 and "different request body" in c.json()["detail"]
    d = upload(alice, clips["long"], {"tracker": "lk"}, headers=h)
    assert d.status_code == 422


def test_cancel_running_stops_quickly_then_retry(server, alice, clips):
    job = upload(alice, clips["long"]).json()
    wait_job(alice, job["id"], until=("running",))
    t0 = time.monotonic()
    r = alice.post(f"/v1/jobs/{job['id']}:cancel")
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    attempts = server.data / "jobs" / job["id"] / "attempts"
    while attempts.exists() and any(attempts.iterdir()) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not (attempts.exists() and any(attempts.iterdir())), "the worker did not stop"
    assert time.monotonic() - t0 < 5
    assert not (server.data / "jobs" / job["id"] / "result").exists()
    assert alice.post(f"/v1/jobs/{job['id']}:cancel").status_code == 409
    r = alice.post(f"/v1/jobs/{job['id']}:retry")
    assert r.status_code == 202 and r.json()["status"] == "queued" and r.json()["attempts"] == 0
    assert wait_job(alice, job["id"])["status"] == "succeeded"
    kinds = [e["kind"] for e in alice.get(f"/v1/jobs/{job['id']}/events").json()["events"]]
    assert kinds.count("canceled") == 1 and kinds.count("retry") == 1 and kinds.count("succeeded") == 1


def test_delete_removes_job_and_files(server, alice, clips):
    job = upload(alice, clips["clip"]).json()
    wait_job(alice, job["id"])
    assert (server.data / "jobs" / job["id"]).exists()
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert not (server.data / "jobs" / job["id"]).exists()
    assert alice.get(f"/v1/jobs/{job['id']}").status_code == 404


def test_delete_running_job(server, alice, clips):
    job = upload(alice, clips["long"]).json()
    wait_job(alice, job["id"], until=("running",))
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 204
    time.sleep(3)  # the worker notices, stops and removes what it was writing
    assert not (server.data / "jobs" / job["id"]).exists()


def test_token_created_by_cli_works(server, clips):
    import subprocess
    import sys

    from svc_helpers import REPO

    out = subprocess.run([sys.executable, "-m", "traceforge.service.cli", "token", "create", "--data", str(server.data),
                          "--name", "carol"], cwd=REPO, capture_output=True, text=True, check=True)
    token = out.stdout.strip()
    assert token.startswith("tf_") and "carol" in out.stderr
    import httpx

    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}) as carol:
        r = upload(carol, clips["clip"])
        assert r.status_code == 202
        assert carol.get("/v1/jobs").json()["jobs"][0]["id"] == r.json()["id"]
    listed = subprocess.run([sys.executable, "-m", "traceforge.service.cli", "token", "list", "--data", str(server.data)],
                            cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert "carol" in listed and token not in listed


def test_health_metrics_openapi(server, alice):
    import httpx

    assert httpx.get(server.url + "/healthz").json() == {"status": "ok"}
    text = httpx.get(server.url + "/metrics").text
    for needle in ('traceforge_jobs{status="succeeded"}', "traceforge_queue_depth", "traceforge_uploaded_bytes_total",
                   'traceforge_stage_seconds_sum{stage="track"}', "traceforge_job_seconds_count"):
        assert needle in text
    spec = httpx.get(server.url + "/openapi.json").json()
    assert "/v1/jobs" in spec["paths"] and "/v1/jobs/{job_id}/archive" in spec["paths"]
    assert "multipart/form-data" in spec["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]
    # No Swagger UI / ReDoc pages: FastAPI's load their JS and CSS from a public CDN.
    assert httpx.get(server.url + "/docs").status_code == 404
    assert httpx.get(server.url + "/redoc").status_code == 404
    assert json.loads(json.dumps(spec))  # serialisable
