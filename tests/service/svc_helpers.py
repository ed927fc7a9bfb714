"""Helpers for the service tests: the real ``serve`` subprocess, polling, archive checks, uploads."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tarfile
import time
from contextlib import contextmanager
from io import BytesIO
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
TOKENS = {"alice": "alice-token-0123456789", "bob": "bob-token-9876543210"}
MAX_UPLOAD_MB = 4
PG_URL = os.environ.get("TRACEFORGE_TEST_PG", "postgresql://postgres@127.0.0.1:5432/test")
TERMINAL = ("succeeded", "failed", "canceled")


def _die_with_parent() -> None:
    """Linux: SIGTERM the server when the test process dies, so a crashed run leaves no server behind
    (its workers follow: they exit when their serve is gone)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def pg_reason() -> str | None:
    """Why the PostgreSQL tests cannot run (None when ``PG_URL`` is reachable)."""
    try:
        import psycopg

        psycopg.connect(PG_URL, connect_timeout=3).close()
        return None
    except Exception as e:  # noqa: BLE001
        return f"PostgreSQL not reachable at {PG_URL} ({type(e).__name__})"


def pg_schema_url() -> str:
    """``PG_URL`` with a fresh schema of its own (drop it with the store's ``drop_schema``)."""
    import uuid

    schema = f"tf_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    return f"{PG_URL}{'&' if '?' in PG_URL else '?'}schema={schema}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m traceforge.service.cli serve`` in a subprocess, logging to ``DATA/serve.log``."""

    def __init__(self, data: Path, config: Path, workers: int | None = 2, lease_s: float = 3.0, heartbeat_s: float = 1.0,
                 extra: list[str] | None = None):
        self.data = data
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        data.mkdir(parents=True, exist_ok=True)
        self.log_path = data.parent / f"{data.name}-serve.log"
        argv = [sys.executable, "-m", "traceforge.service.cli", "-v", "serve", "--data", str(data), "--port", str(self.port),
                *(("--workers", str(workers)) if workers is not None else ()), "--config", str(config),
                "--lease-s", str(lease_s),
                "--heartbeat-s", str(heartbeat_s), "--poll-s", "0.2", "--backoff-s", "0.5",
                "--max-upload-mb", str(MAX_UPLOAD_MB), "--no-access-log", *(extra or [])]
        env = dict(os.environ, TRACEFORGE_API_TOKENS=",".join(f"{o}:{t}" for o, t in TOKENS.items()),
                   PYTHONPATH=str(REPO), GLOG_minloglevel="2")
        self.log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     preexec_fn=_die_with_parent)
        self._wait_healthy()

    def _wait_healthy(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited with {self.proc.returncode}:\n{self.tail()}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"serve did not become healthy in {timeout} s:\n{self.tail()}")

    def tail(self, n: int = 60) -> str:
        self.log.flush()
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])

    def client(self, owner: str | None = "alice", **kw) -> httpx.Client:
        headers = {"Authorization": f"Bearer {TOKENS[owner]}"} if owner else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=kw.pop("timeout", 30), **kw)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def __enter__(self) -> "Server":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


@contextmanager
def server_on_store(kind: str, data: Path, config: Path, **kw):
    """A :class:`Server` on SQLite (``kind`` "sqlite") or on a fresh PostgreSQL schema (skipped when
    PostgreSQL is unreachable, dropped afterwards); yields ``(server, db_url or None)``."""
    import pytest

    url = None
    if kind == "postgres":
        why = pg_reason()
        if why:
            pytest.skip(why)
        url = pg_schema_url()
        kw["extra"] = [*kw.get("extra", []), "--db", url]
    with Server(data, config, **kw) as srv:
        yield srv, url
    if url is not None:
        from traceforge.workers.stores import open_store

        open_store(data, url, init=False).drop_schema()  # type: ignore[attr-defined]


def wait_job(client: httpx.Client, job_id: str, timeout: float = 60, until=TERMINAL) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        if job["status"] in until:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s: {job}")
        time.sleep(0.1)


def check_archive(data: bytes, video_id: str) -> dict:
    """Open a job archive as a WebDataset shard; check manifest and every triplet's files, and that its
    samples are the triplets and nothing else. Returns the manifest."""
    import numpy as np

    with tarfile.open(fileobj=BytesIO(data)) as tar:
        members = tar.getmembers()
        names = [m.name for m in members]
        assert all(m.isfile() for m in members)
        assert names[-1] == f"{video_id}/manifest.json", names[-3:]
        manifest = json.loads(tar.extractfile(names[-1]).read())
        assert manifest["status"] == "done" and manifest["n_chunks"] == len(manifest["chunks"]) > 0
        assert manifest["contract"] == 3 and manifest["n_triplets"] == len(manifest["triplets"])
        keys = [f"{video_id}/{t['key']}" for t in manifest["triplets"]]
        assert keys == [f"{video_id}/{k}" for c in manifest["chunks"] for k in c["triplets"]]
        # WebDataset: a sample's files are contiguous and share the prefix before the first dot.
        seen: list[str] = []
        for n in names[:-1]:
            base = n.split("/")[-1]
            k = n[: len(n) - len(base)] + base.split(".", 1)[0]
            if not seen or seen[-1] != k:
                assert k not in seen, f"files of {k} are not contiguous"
                seen.append(k)
        assert seen == keys  # one sample per triplet, and no other sample
        assert len(names) == len(set(names)), "duplicate members"
        for k in keys:
            for field in ("rgb.jpg", "trace.npy", "valid.npy", "json"):
                assert f"{k}.{field}" in names, f"{k}.{field} missing"
        for c in manifest["chunks"]:  # contract v3: a chunk's raw arrays once, on its first triplet
            assert f"{video_id}/{c['triplets'][0]}.chunk_raw.npz" in names
            trace = np.load(BytesIO(tar.extractfile(f"{k}.trace.npy").read()))
            meta = json.loads(tar.extractfile(f"{k}.json").read())
            assert trace.ndim == 3 and trace.shape[1] == meta["steps"] and np.isfinite(trace).any()
    return manifest



def upload(client: httpx.Client, path: Path, options: dict | str | None = None, name: str | None = None,
           headers: dict | None = None) -> httpx.Response:
    files = {"file": (name or path.name, path.read_bytes(), "video/mp4")}
    data = {}
    if options is not None:
        data["options"] = options if isinstance(options, str) else json.dumps(options)
    return client.post("/v1/jobs", files=files, data=data, headers=headers or {})
