"""Bad requests and bad inputs: each gets its documented 4xx (or a failed job with a clear reason),
and the server stays up."""

from __future__ import annotations

import json
import socket

import httpx
import pytest
from svc_helpers import MAX_UPLOAD_MB, TOKENS, upload, wait_job


def _detail(r: httpx.Response) -> str:
    return json.dumps(r.json()["detail"])


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong-token"}, {"Authorization": "Basic YTpi"},
                                     {"Authorization": "Bearer"}], ids=["missing", "wrong", "basic", "no-token"])
def test_auth_required(server, clips, headers):
    with httpx.Client(base_url=server.url, headers=headers) as c:
        for r in (c.get("/v1/jobs"), c.get("/v1/jobs/x"), upload(c, clips["clip"])):
            assert r.status_code == 401, r.text
            assert r.headers["www-authenticate"] == "Bearer"


def test_other_owners_job_is_invisible(bob, done_job):
    jid = done_job["id"]
    for r in (bob.get(f"/v1/jobs/{jid}"), bob.get(f"/v1/jobs/{jid}/archive"), bob.get(f"/v1/jobs/{jid}/chunks/0/json"),
              bob.post(f"/v1/jobs/{jid}:retry"), bob.post(f"/v1/jobs/{jid}:cancel"), bob.delete(f"/v1/jobs/{jid}"),
              bob.get(f"/v1/jobs/{jid}/events")):
        assert r.status_code == 404 and "no job" in r.text
    # Same answer as for an id that does not exist: nothing leaks about other owners' jobs.
    assert bob.get(f"/v1/jobs/{jid}").json() == {"detail": f"no job {jid!r}"}


@pytest.mark.parametrize("path", ["/v1/jobs/nope", "/v1/jobs/nope/archive", "/v1/jobs/nope/manifest",
                                  "/v1/jobs/nope/chunks/0/json"])
def test_unknown_job(alice, path):
    assert alice.get(path).status_code == 404


@pytest.mark.parametrize("content,status,needle", [
    (b"", 422, "empty"),
    (b"hello, I am a text file\n" * 10, 415, "not a supported video"),
    (b"\x89PNG\r\n\x1a\n" + b"\x00" * 100, 415, "89 50 4e 47"),
    (b"RIFF\x00\x00\x00\x00WAVEfmt " + b"\x00" * 100, 415, "not a supported"),
], ids=["empty", "text", "png", "wav"])
def test_rejected_content(alice, content, status, needle):
    r = alice.post("/v1/jobs", files={"file": ("clip.mp4", content)})
    assert r.status_code == status and needle in _detail(r)


@pytest.mark.parametrize("options,needle", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "must be a JSON object"),
    ('{"colour": "red"}', "colour"),
    ('{"intrinsics": {"fx": 100, "fy": 100, "cx": 1}}', "fx, fy, cx, cy"),
    ('{"intrinsics": {"fx": -1, "fy": 100, "cx": 1, "cy": 1}}', "positive"),
    ('{"segments": [{"frames": [10, 5]}]}', "0 <= start < end"),
    ('{"segments": [{"frames": [0, 5], "seconds": [0, 1]}]}', "exactly one"),
    ('{"config": {"chunk": {"windw": 3}}}', "windw"),
    ('{"tracker": "../../bin/sh"}', "pattern"),
    ('{"depth_camera": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}}', "color_from_depth"),
    ('{"depth_camera": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "color_from_depth": '
     '[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}', "must be a 4x4 rigid"),
    ('{"intrinsics": {"fx": 100, "fy": 100, "cx": 1, "cy": 1, "dist": [NaN, 0, 0, 0]}}', "NaN is not a JSON number"),
    ('{"intrinsics": {"fx": 100, "fy": 100, "cx": 1, "cy": 1, "dist": [1e999, 0, 0, 0]}}', "finite"),
    ('{"fps": Infinity}', "Infinity is not a JSON number"),
    ('{"config": ' + '[' * 20000 + ']' * 20000 + '}', "nested too deeply"),
    ('{"segments": [{"frames": ' + '[' * 40 + ']' * 40 + '}]}', "nested deeper than 16"),
    ('{"fps": ' + '9' * 5000 + '}', "not valid JSON"),
], ids=["json", "array", "unknown", "partial-K", "neg-focal", "segment-order", "segment-both", "config-key", "name",
        "depth-camera-half", "depth-camera-not-rigid", "dist-nan", "dist-inf", "fps-inf", "nested-20000",
        "nested-40", "int-5000-digits"])
def test_invalid_options(alice, clips, options, needle):
    before = alice.get("/v1/jobs", params={"page_size": 1}).json()["jobs"]
    r = upload(alice, clips["clip"], options)
    assert r.status_code == 422, r.text
    assert needle in _detail(r)
    assert alice.get("/v1/jobs", params={"page_size": 1}).json()["jobs"] == before  # nothing was stored


def test_not_multipart(alice):
    r = alice.post("/v1/jobs", json={"file": "clip.mp4"})
    assert r.status_code == 415 and "multipart/form-data" in r.text


def test_missing_and_unknown_fields(alice, clips):
    r = alice.post("/v1/jobs", files={"options": (None, "{}")})
    assert r.status_code == 422 and "missing form field 'file'" in r.text
    r = alice.post("/v1/jobs", files={"file": ("a.mp4", clips["clip"].read_bytes()), "extra": (None, "x")})
    assert r.status_code == 422 and "unknown form field 'extra'" in r.text
    data = clips["clip"].read_bytes()
    r = alice.post("/v1/jobs", files=[("file", ("a.mp4", data)), ("file", ("b.mp4", data))])
    assert r.status_code == 422 and "more than one" in r.text


@pytest.mark.parametrize("boundary,length", [("", 0), ('""', 0), ("b" * 300, 300)], ids=["empty", "quoted-empty", "long"])
def test_bad_multipart_boundary(alice, boundary, length):
    r = alice.post("/v1/jobs", content=b"--x\r\n", headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 415, r.text
    assert r.json()["detail"] == f"the multipart/form-data boundary must be 1 to 256 characters, not {length}"


def test_cut_off_multipart_body(alice):
    body = b"--xyz\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.mp4\"\r\n\r\n\x00\x00\x00\x18ftyp"
    r = alice.post("/v1/jobs", content=body, headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    assert r.status_code == 422 and "cut short" in r.text


def test_bad_idempotency_key(alice, clips):
    r = upload(alice, clips["clip"], headers={"Idempotency-Key": "x" * 300})
    assert r.status_code == 422 and "Idempotency-Key" in r.text


def test_huge_declared_size_is_rejected_before_reading(server):
    head = (f"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKENS['alice']}\r\n"
            "Content-Type: multipart/form-data; boundary=abc\r\nContent-Length: 1000000000000\r\n\r\n--abc\r\n")
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        s.sendall(head.encode())
        resp = b""
        while chunk := s.recv(65536):  # the server answers and closes without reading the body
            resp += chunk
        resp = resp.decode(errors="replace")
    assert resp.startswith("HTTP/1.1 413"), resp[:200]
    assert "exceeds the upload limit" in resp


def test_body_over_limit_is_cut_off(alice, clips, server):
    big = b"\x00\x00\x00\x18ftypisom" + b"\x00" * (MAX_UPLOAD_MB * 2**20 + 10)
    r = alice.post("/v1/jobs", files={"file": ("big.mp4", big)})
    assert r.status_code == 413 and "larger than the limit" in r.text
    assert not any((server.data / "incoming").iterdir()), "the partial upload must be removed"


def test_path_traversal_names_are_sanitised(alice, server, clips):
    for name in ("../../../../tmp/evil.mp4", "..\\..\\windows\\evil.mp4", "/etc/passwd", "....mp4", "a\x00b.mp4"):
        r = upload(alice, clips["clip"], name=name)
        assert r.status_code == 202, r.text
        job = r.json()
        stored = job["input"]["name"]
        assert "/" not in stored and "\\" not in stored and not stored.startswith(".") and stored.endswith(".mp4")
        assert (server.data / "jobs" / job["id"] / "input" / stored).is_file()
        alice.delete(f"/v1/jobs/{job['id']}")
    assert not (server.data.parent / "tmp").exists()


@pytest.mark.parametrize("cut,needle", [(600, "not a video"), (3000, "no frame could be decoded")])
def test_truncated_video_fails_with_reason(alice, clips, cut, needle):
    r = alice.post("/v1/jobs", files={"file": ("cut.mp4", clips["clip"].read_bytes()[:cut])})
    assert r.status_code == 202
    job = wait_job(alice, r.json()["id"])
    assert job["status"] == "failed" and job["attempts"] == 1, job  # bad input: no retry
    assert job["error"].startswith("cut.mp4:") and needle in job["error"] and "/jobs/" not in job["error"]


def test_unknown_backend_fails_with_reason(alice, clips):
    job = wait_job(alice, upload(alice, clips["clip"], {"tracker": "nosuch"}).json()["id"])
    assert job["status"] == "failed" and job["attempts"] == 1 and "nosuch" in job["error"]


def test_results_before_success_and_retry_of_running(alice, clips):
    job = upload(alice, clips["long"]).json()
    for path in ("archive", "manifest", "chunks/0/json"):
        r = alice.get(f"/v1/jobs/{job['id']}/{path}")
        assert r.status_code == 409 and "results exist once it has succeeded" in r.text
    wait_job(alice, job["id"], until=("running",))
    r = alice.post(f"/v1/jobs/{job['id']}:retry")
    assert r.status_code == 409 and "running" in r.text
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 404  # delete twice


def test_retry_of_succeeded_and_cancel_of_finished(alice, done_job):
    assert alice.post(f"/v1/jobs/{done_job['id']}:retry").status_code == 409
    assert alice.post(f"/v1/jobs/{done_job['id']}:cancel").status_code == 409


def test_range_past_the_end(alice, done_job):
    size = int(alice.head(f"/v1/jobs/{done_job['id']}/archive").headers["content-length"])
    r = alice.get(f"/v1/jobs/{done_job['id']}/archive", headers={"Range": f"bytes={size}-{size + 10}"})
    assert r.status_code == 416 and r.headers["content-range"] == f"bytes */{size}"
    r = alice.get(f"/v1/jobs/{done_job['id']}/archive", headers={"Range": "bytes=oops"})
    assert r.status_code == 400


# ".." itself never arrives: HTTP clients remove dot segments, so it routes nowhere (404).
@pytest.mark.parametrize("file,status", [("..", 404), ("rgb..jpg", 400), ("x;y", 400), ("%2e%2e", 400),
                                         ("..%2F..%2Fmanifest.json", 404), ("nothing.bin", 404), ("depth", 404)])
def test_bad_chunk_file(alice, done_job, file, status):
    r = alice.get(f"/v1/jobs/{done_job['id']}/chunks/0/{file}")
    assert r.status_code == status, r.text


@pytest.mark.parametrize("job_id", ["%00", "a%00b", "x" * 65, "abc%0A", "%ED%A0%80"], ids=["nul", "inner-nul", "long",
                                                                                         "newline", "surrogate"])
def test_impossible_job_ids(alice, job_id):
    """Ids no job can have get the same 404 as unknown ones (on PostgreSQL a NUL used to be a 500)."""
    for r in (alice.get(f"/v1/jobs/{job_id}"), alice.get(f"/v1/jobs/{job_id}/events"),
              alice.get(f"/v1/jobs/{job_id}/chunks/0/json"), alice.post(f"/v1/jobs/{job_id}:retry"),
              alice.delete(f"/v1/jobs/{job_id}")):
        assert r.status_code == 404 and "no job" in r.text, (r.request.url, r.text)


def test_bad_chunk_index(alice, done_job):
    assert alice.get(f"/v1/jobs/{done_job['id']}/chunks/99/json").status_code == 404
    assert alice.get(f"/v1/jobs/{done_job['id']}/chunks/-1/json").status_code == 422
    assert alice.get(f"/v1/jobs/{done_job['id']}/chunks/x/json").status_code == 422


@pytest.mark.parametrize("params,status", [({"page_token": "garbage"}, 400), ({"page_token": "eyJ2IjogMn0"}, 400),
                                           ({"page_size": 0}, 422), ({"page_size": 100000}, 422),
                                           ({"status": "exploded"}, 422)])
def test_bad_list_params(alice, params, status):
    assert alice.get("/v1/jobs", params=params).status_code == status


def test_server_still_up(server):
    assert httpx.get(server.url + "/healthz").json() == {"status": "ok"}
    assert server.proc.poll() is None
