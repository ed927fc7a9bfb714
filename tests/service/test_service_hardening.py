"""Issue 32 against the real ``serve`` (SQLite, 2 workers): option text and types, slash redirects,
HEAD, security headers on HTML, a report whose output vanished, and chunked bodies over the limit."""

from __future__ import annotations

import json
import shutil
import socket

import httpx
import pytest
from svc_helpers import MAX_UPLOAD_MB, TOKENS, upload, wait_job


@pytest.mark.parametrize("options,where", [
    ({"color_topic": "x\u0000"}, ["options", "color_topic"]),
    ({"depth_topic": "/d\u0000"}, ["options", "depth_topic"]),
    ({"instruction": "pick\u001b[31m up"}, ["options", "instruction"]),
    ({"segments": [{"frames": [0, 9], "instruction": "a\u0085b"}]}, ["options", "segments", 0, "instruction"]),
    ({"config": {"chunk": {"method": "fixed\u0000"}}}, ["options", "config", "chunk", "method"]),
], ids=["color-nul", "depth-nul", "escape", "segment-c1", "config-nul"])
def test_control_characters_in_options_are_422(alice, clips, options, where):
    r = upload(alice, clips["clip"], options)
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"] == where and err["type"] == "control_character" and "control character U+" in err["msg"]


@pytest.mark.parametrize("fps,ok", [(True, False), ("30", False), (1e-300, False), (0.05, False), (5000, False),
                                    (0.1, True), (1000, True)])
def test_fps_is_a_realistic_number(alice, clips, fps, ok):
    r = upload(alice, clips["clip"], {"fps": fps})
    assert r.status_code == (202 if ok else 422), r.text
    if ok:
        assert alice.delete(f"/v1/jobs/{r.json()['id']}").status_code == 204
    else:
        assert r.json()["detail"][0]["loc"] == ["options", "fps"]


def _raw(port: int, request: str) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request.encode())
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out.decode(errors="replace")


@pytest.mark.parametrize("path", ["/v1/jobs/", "/v1/jobs//", "/healthz/"])
def test_trailing_slash_is_answered_without_a_redirect(server, path):
    resp = _raw(server.port, f"GET {path} HTTP/1.1\r\nHost: evil.example\r\nAuthorization: Bearer {TOKENS['alice']}"
                             "\r\nConnection: close\r\n\r\n")
    head = resp.partition("\r\n\r\n")[0].lower()
    assert resp.startswith("HTTP/1.1 200"), resp[:300]
    assert "location:" not in head and "evil.example" not in resp


def test_head_answers_wherever_get_does(server, alice, done_job):
    base = f"/v1/jobs/{done_job['id']}"
    key = alice.get(f"{base}/manifest").json()["triplets"][0]["key"]
    paths = ["/healthz", "/metrics", "/openapi.json", "/", "/web/app.js", "/v1/jobs", base, f"{base}/events",
             f"{base}/archive", f"{base}/manifest", f"{base}/chunks/0/json", f"{base}/triplets/{key}/rgb.jpg",
             "/v1/jobs/nope"]
    for path in paths:
        got, head = alice.get(path), alice.head(path)
        assert head.status_code == got.status_code, (path, head.status_code, got.status_code)
        assert head.content == b"", path
        if "content-length" in got.headers:
            assert head.headers["content-length"] == got.headers["content-length"], path
        assert head.headers.get("content-type") == got.headers.get("content-type"), path


def _assert_html_headers(r: httpx.Response) -> None:
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp and "script-src 'self'" in csp, csp
    assert r.headers["x-content-type-options"] == "nosniff" and r.headers["x-frame-options"] == "DENY"


def test_html_answers_carry_security_headers(server, alice, done_job):
    page = httpx.get(server.url + "/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    _assert_html_headers(page)
    _assert_html_headers(httpx.head(server.url + "/"))
    pytest.importorskip("matplotlib", reason="the report extra (matplotlib) is not installed")
    report = alice.get(f"/v1/jobs/{done_job['id']}/report")
    assert report.status_code == 200
    _assert_html_headers(report)
    assert "x-frame-options" not in alice.get("/v1/jobs").headers  # JSON answers are left alone


def test_report_of_output_removed_underneath_is_410(server, alice, clips):
    """What a DELETE racing the report leaves: the manifest still there, the triplet files gone."""
    pytest.importorskip("matplotlib", reason="the report extra (matplotlib) is not installed")
    job = wait_job(alice, upload(alice, clips["clip"]).json()["id"])
    assert job["status"] == "succeeded", job
    folder = server.data / "jobs" / job["id"] / "result" / job["video_id"]
    for p in folder.iterdir():
        if p.name != "manifest.json":
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    r = alice.get(f"/v1/jobs/{job['id']}/report")
    assert r.status_code == 410 and "removed" in r.json()["detail"], r.text
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert alice.get(f"/v1/jobs/{job['id']}/report").status_code == 404


def _chunked_body(clip: bytes, preamble: bytes = b"", epilogue: bytes = b""):
    part = b'--xyz\r\nContent-Disposition: form-data; name="file"; filename="c.mp4"\r\n\r\n'
    for i in range(0, len(preamble), 1 << 20):
        yield preamble[i:i + (1 << 20)]
    yield (b"\r\n" if preamble else b"") + part + clip + b"\r\n--xyz--\r\n"
    for i in range(0, len(epilogue), 1 << 20):
        yield epilogue[i:i + (1 << 20)]


@pytest.mark.parametrize("where", ["preamble", "epilogue"])
def test_chunked_body_counts_every_byte(alice, clips, server, where):
    """With Transfer-Encoding: chunked there is no Content-Length to refuse; the bytes the multipart
    parser skips (before the first boundary, after the last) count against the limit all the same."""
    before = alice.get("/v1/jobs", params={"page_size": 1}).json()["jobs"]
    filler = b"x" * ((MAX_UPLOAD_MB + 2) << 20)
    kw = {where: filler}
    r = alice.post("/v1/jobs", content=_chunked_body(clips["clip"].read_bytes(), **kw),
                   headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    assert r.request.headers.get("transfer-encoding") == "chunked"
    assert r.status_code == 413 and "exceeds the upload limit" in r.json()["detail"], r.text[:300]
    assert alice.get("/v1/jobs", params={"page_size": 1}).json()["jobs"] == before
    assert not list((server.data / "incoming").glob(".*.part"))
    small = alice.post("/v1/jobs", content=_chunked_body(clips["clip"].read_bytes(), **{where: b"y" * 1000}),
                       headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    assert small.status_code == 202, small.text  # a small preamble or epilogue is still fine
    assert alice.delete(f"/v1/jobs/{small.json()['id']}").status_code == 204
    assert json.loads(httpx.get(server.url + "/healthz").text) == {"status": "ok"}
