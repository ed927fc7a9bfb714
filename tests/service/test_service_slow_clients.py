"""Connections that never finish their headers (issue 32, row 2), against a real ``serve``: 200 that
send nothing and 200 that send one header byte every half second are all closed within the header
deadline, while ``/healthz`` and an upload from a well-behaved client still succeed, and the
server's open files come back down."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time

import httpx
import pytest
from svc_helpers import REPO, TOKENS, Server

HEADER_TIMEOUT_S = 2.0
N_IDLE = N_SLOW = 200
SLACK_S = 3.0  # scheduling on a busy 2-core machine
DRIP_S = 0.5
SLOW_HEADER = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 64  # never ends in time


@pytest.fixture(scope="module")
def deadline_server(tmp_path_factory, clips):
    with Server(tmp_path_factory.mktemp("slow") / "data", clips["cfg"], workers=0,
                extra=["--header-timeout-s", str(HEADER_TIMEOUT_S)]) as srv:
        yield srv


def _open_files(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


async def _held(port: int, drip: bool) -> float:
    """Open a connection (dripping header bytes if ``drip``); seconds until the server closed it."""
    t0 = time.monotonic()
    reader, writer = await asyncio.open_connection("127.0.0.1", port)

    async def trickle() -> None:
        for i in range(len(SLOW_HEADER)):  # bounded: at most len(SLOW_HEADER) * DRIP_S seconds
            try:
                writer.write(SLOW_HEADER[i:i + 1])
                await writer.drain()
            except OSError:
                return
            await asyncio.sleep(DRIP_S)

    task = asyncio.create_task(trickle()) if drip else None
    try:
        data = await asyncio.wait_for(reader.read(65536), HEADER_TIMEOUT_S + SLACK_S + 2)
        assert data == b"" or data.startswith(b"HTTP/1.1 4"), data[:100]  # closed, with no answer or a 4xx
        return time.monotonic() - t0
    except ConnectionError:  # reset by the server: closed too
        return time.monotonic() - t0
    except asyncio.TimeoutError:
        return float("inf")  # still open long after the deadline
    finally:
        if task is not None:
            task.cancel()
        writer.close()


async def _attack_and_serve(srv: Server, clip: bytes) -> tuple[list[float], int, int, dict]:
    held = [asyncio.create_task(_held(srv.port, drip=i >= N_IDLE)) for i in range(N_IDLE + N_SLOW)]
    await asyncio.sleep(0.5)  # all connected and waiting
    fds_during = _open_files(srv.proc.pid)
    async with httpx.AsyncClient(base_url=srv.url, timeout=10,
                                 headers={"Authorization": f"Bearer {TOKENS['alice']}"}) as c:
        health = (await c.get("/healthz")).status_code
        r = await c.post("/v1/jobs", files={"file": ("ok.mp4", clip, "video/mp4")})
    return await asyncio.gather(*held), health, fds_during, {"status": r.status_code, "text": r.text[:200]}


def test_idle_and_slow_header_connections_are_closed(deadline_server, clips):
    pid = deadline_server.proc.pid
    before = _open_files(pid)
    t0 = time.monotonic()
    closed_after, health, fds_during, up = asyncio.run(_attack_and_serve(deadline_server, clips["clip"].read_bytes()))
    took = time.monotonic() - t0
    late = [t for t in closed_after if t > HEADER_TIMEOUT_S + SLACK_S]
    print(f"\n{len(closed_after)} connections, closed after {min(closed_after):.2f}..{max(closed_after):.2f} s "
          f"(deadline {HEADER_TIMEOUT_S} s); server files {before} -> {fds_during} -> {_open_files(pid)}; {took:.1f} s")
    assert not late, f"{len(late)} of {len(closed_after)} connections outlived the header deadline"
    assert min(closed_after) >= HEADER_TIMEOUT_S - 0.1  # the deadline, not an early cut
    assert fds_during >= before + N_IDLE + N_SLOW - 10  # they really were all open at once
    assert health == 200 and up["status"] == 202, up
    deadline = time.monotonic() + 5
    while _open_files(pid) > before + 5 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _open_files(pid) <= before + 5, "the server still holds the connections' files"
    assert httpx.get(deadline_server.url + "/healthz").status_code == 200


def test_a_slow_body_is_not_cut_by_the_header_deadline(deadline_server, clips):
    """The deadline covers headers only: an upload body sent over longer than it is accepted."""
    data = clips["clip"].read_bytes()

    def pieces():
        step = len(data) // 4 + 1
        for i in range(0, len(data), step):
            time.sleep(HEADER_TIMEOUT_S / 2)
            yield data[i:i + step]

    with deadline_server.client("alice") as c:
        body = b'--xyz\r\nContent-Disposition: form-data; name="file"; filename="slow.mp4"\r\n\r\n'
        r = c.post("/v1/jobs", content=(p for p in [body, *pieces(), b"\r\n--xyz--\r\n"]),
                   headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    assert r.status_code == 202, r.text


def test_connections_beyond_the_cap_get_503_until_the_deadline_frees_them(tmp_path, clips):
    """--limit-concurrency 5: with 8 silent connections held, a request is 503; once the header
    deadline has closed them, the same request is served."""
    import socket

    with Server(tmp_path / "data", clips["cfg"], workers=0,
                extra=["--header-timeout-s", str(HEADER_TIMEOUT_S), "--limit-concurrency", "5"]) as srv:
        held = [socket.create_connection(("127.0.0.1", srv.port), timeout=10) for _ in range(8)]
        try:
            time.sleep(0.3)
            assert httpx.get(srv.url + "/healthz").status_code == 503
            time.sleep(HEADER_TIMEOUT_S + 1)
            assert all(s.recv(1) == b"" for s in held)  # closed by the server
            assert httpx.get(srv.url + "/healthz").status_code == 200
        finally:
            for s in held:
                s.close()


@pytest.mark.parametrize("flag,value", [("--header-timeout-s", "0"), ("--limit-concurrency", "0"),
                                        ("--limit-concurrency", "lots")])
def test_connection_settings_are_checked(tmp_path, flag, value):
    r = subprocess.run([sys.executable, "-m", "traceforge.service.cli", "serve", "--data", str(tmp_path), "--workers",
                        "0", flag, value], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and flag in r.stderr and repr(value) in r.stderr, r.stderr
