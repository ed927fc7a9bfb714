"""HTTP details of the API against a real ``serve``: stalled upload bodies, page-token bounds, a
duplicate ``options`` field, range sets, ``If-None-Match``."""

from __future__ import annotations

import base64
import json
import socket
import subprocess
import sys
import time

import httpx
import pytest
from svc_helpers import REPO, TOKENS, Server, upload

IDLE_S = 1.5


@pytest.fixture(scope="module")
def idle_server(tmp_path_factory, clips):
    """A server with no workers and a short upload idle time."""
    with Server(tmp_path_factory.mktemp("idle") / "data", clips["cfg"], workers=0,
                extra=["--upload-idle-s", str(IDLE_S)]) as srv:
        yield srv


def _parts(data) -> list:
    return [p for p in (data / "incoming").glob(".*.part")] if (data / "incoming").exists() else []


def _upload_head(port: int, length: int) -> bytes:
    return (f"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {TOKENS['alice']}\r\n"
            f"Content-Type: multipart/form-data; boundary=xyz\r\nContent-Length: {length}\r\n\r\n").encode()


def _file_part(name: str = "a.mp4") -> bytes:
    return f'--xyz\r\nContent-Disposition: form-data; name="file"; filename="{name}"\r\n\r\n'.encode()


def test_stalled_body_is_abandoned(idle_server):
    """50 KB of a declared 300 KB body, then silence: 400 RequestTimeout, the connection closed, the
    partial file removed, no job."""
    sent = _file_part() + b"\x00\x00\x00\x18ftypisom" + b"\x00" * 50_000
    with socket.create_connection(("127.0.0.1", idle_server.port), timeout=IDLE_S + 10) as s:
        s.sendall(_upload_head(idle_server.port, 300_000) + sent)
        deadline = time.monotonic() + IDLE_S
        while not _parts(idle_server.data) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(_parts(idle_server.data)) == 1, "the upload should be in progress in DATA/incoming"
        t0 = time.monotonic()
        resp = b""
        while chunk := s.recv(65536):  # returns b"" once the server has closed the connection
            resp += chunk
        waited = time.monotonic() - t0
    text = resp.decode(errors="replace")
    assert text.startswith("HTTP/1.1 400"), text[:300]
    head, _, body = text.partition("\r\n\r\n")
    assert "connection: close" in head.lower()
    detail = json.loads(body)["detail"]
    assert detail.startswith("RequestTimeout:") and f"for {IDLE_S:g} s" in detail and "after " in detail, detail
    assert waited < IDLE_S + 5, f"answered after {waited:.1f} s"
    assert _parts(idle_server.data) == [], "the partial upload must be removed"
    with idle_server.client("alice") as c:
        assert c.get("/v1/jobs").json()["jobs"] == []


def test_slow_steady_body_is_accepted(idle_server, clips):
    """The limit is on silence, not on the whole upload: pieces 0.5 s apart over ~2.5 s get through."""
    data = clips["clip"].read_bytes()
    body = _file_part("slow.mp4") + data + b"\r\n--xyz--\r\n"
    pieces = [body[i:i + len(body) // 5 + 1] for i in range(0, len(body), len(body) // 5 + 1)]
    with socket.create_connection(("127.0.0.1", idle_server.port), timeout=30) as s:
        s.sendall(_upload_head(idle_server.port, len(body)))
        for piece in pieces:
            time.sleep(0.5)
            s.sendall(piece)
        resp = s.recv(65536).decode(errors="replace")
    assert resp.startswith("HTTP/1.1 202"), resp[:300]
    with idle_server.client("alice") as c:
        assert [j["input"]["name"] for j in c.get("/v1/jobs").json()["jobs"]] == ["slow.mp4"]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_upload_idle_setting_is_checked(tmp_path, value):
    r = subprocess.run([sys.executable, "-m", "traceforge.service.cli", "serve", "--data", str(tmp_path), "--workers", "0",
                        "--upload-idle-s", value], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--upload-idle-s" in r.stderr and repr(value) in r.stderr, r.stderr


def _token(before) -> str:
    return base64.urlsafe_b64encode(json.dumps({"v": 1, "before": before}).encode()).decode().rstrip("=")


@pytest.mark.parametrize("before", [2**63, 2**64 + 5, 10**40, -1, 0, 1.5, "7", None, [3]],
                         ids=["2^63", "2^64", "1e40", "negative", "zero", "float", "string", "null", "list"])
def test_page_token_out_of_range(alice, before):
    r = alice.get("/v1/jobs", params={"page_token": _token(before)})
    assert r.status_code == 400, r.text
    assert "invalid page_token" in r.json()["detail"]


def test_page_token_at_the_limit(alice):
    r = alice.get("/v1/jobs", params={"page_token": _token(2**63 - 1), "page_size": 1})
    assert r.status_code == 200, r.text


def test_duplicate_options_field(alice, clips, server):
    before = alice.get("/v1/jobs", params={"page_size": 200}).json()["jobs"]
    files = [("file", ("a.mp4", clips["clip"].read_bytes())), ("options", (None, '{"fps": 10}')),
             ("options", (None, '{"fps": 20}'))]
    r = alice.post("/v1/jobs", files=files)
    assert r.status_code == 422, r.text
    assert "duplicate field 'options'" in r.json()["detail"]
    assert alice.get("/v1/jobs", params={"page_size": 200}).json()["jobs"] == before
    assert _parts(server.data) == []


def _archive(alice, done_job) -> tuple[str, bytes]:
    url = f"/v1/jobs/{done_job['id']}/archive"
    return url, alice.get(url).content


def test_range_set_with_a_part_past_the_end(alice, done_job):
    url, full = _archive(alice, done_job)
    size = len(full)
    r = alice.get(url, headers={"Range": f"bytes=0-9,{size}-{size + 10}"})
    assert r.status_code == 206, r.text
    assert r.headers["content-range"] == f"bytes 0-9/{size}" and r.content == full[:10]
    assert r.headers["etag"]
    r = alice.get(url, headers={"Range": f"bytes=-0, {size + 5}-, 100-199"})
    assert r.status_code == 206 and r.headers["content-range"] == f"bytes 100-199/{size}" and r.content == full[100:200]
    r = alice.get(url, headers={"Range": f"bytes={size}-,{size + 1}-{size + 9},-0"})
    assert r.status_code == 416 and r.headers["content-range"] == f"bytes */{size}"


def test_range_set_with_a_huge_start(alice, done_job):
    """A first-pos of thousands of digits is past the end like any other (Python refuses to convert it)."""
    url, full = _archive(alice, done_job)
    r = alice.get(url, headers={"Range": f"bytes=0-9,{'9' * 5000}-"})
    assert r.status_code == 206 and r.headers["content-range"] == f"bytes 0-9/{len(full)}" and r.content == full[:10]
    r = alice.get(url, headers={"Range": f"bytes={'9' * 5000}-,{'0' * 3000}{len(full)}-"})
    assert r.status_code == 416


def test_range_set_of_two_parts_is_multipart(alice, done_job):
    url, full = _archive(alice, done_job)
    r = alice.get(url, headers={"Range": f"bytes=0-9,{len(full)}-,20-29"})
    assert r.status_code == 206
    ctype = r.headers["content-type"]
    assert ctype.startswith("multipart/byteranges; boundary=")
    boundary = ctype.split("boundary=", 1)[1].encode()
    parts = [p for p in r.content.split(b"--" + boundary) if p.strip() not in (b"", b"--")]
    assert len(parts) == 2
    for part, (a, b) in zip(parts, [(0, 9), (20, 29)]):
        head, _, data = part.partition(b"\r\n\r\n")
        assert f"Content-Range: bytes {a}-{b}/{len(full)}".encode() in head
        assert data.removesuffix(b"\r\n") == full[a:b + 1]


def test_if_none_match(alice, done_job):
    base = f"/v1/jobs/{done_job['id']}"
    for path in ("/archive", "/manifest", "/chunks/0/json", "/chunks/1/trace.npy"):
        first = alice.get(base + path)
        assert first.status_code == 200, path
        etag = first.headers["etag"]
        for inm in (etag, "*", f"W/{etag}", f'"nope", {etag}'):
            r = alice.get(base + path, headers={"If-None-Match": inm})
            assert r.status_code == 304 and r.content == b"" and r.headers["etag"] == etag, (path, inm, r.status_code)
        r = alice.get(base + path, headers={"If-None-Match": '"nope"'})
        assert r.status_code == 200 and r.content == first.content
    etag = alice.head(base + "/archive").headers["etag"]
    r = alice.head(base + "/archive", headers={"If-None-Match": etag})
    assert r.status_code == 304 and r.headers["etag"] == etag
    r = alice.get(base + "/archive", headers={"If-None-Match": etag, "Range": "bytes=0-9"})
    assert r.status_code == 304  # If-None-Match is evaluated before Range (RFC 9110 section 13.2.2)
    r = alice.get(base + "/archive", headers={"Range": "bytes=0-9"})
    assert r.status_code == 206 and r.headers["etag"] == etag


def test_results_not_ready_are_not_304(alice, clips, server):
    """If-None-Match never hides a missing result."""
    job = upload(alice, clips["long"]).json()
    r = alice.get(f"/v1/jobs/{job['id']}/archive", headers={"If-None-Match": "*"})
    assert r.status_code == 409
    assert alice.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert httpx.get(server.url + "/healthz").status_code == 200
