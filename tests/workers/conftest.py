"""Fixtures for the queue tests: the same job-store suite over SQLite and PostgreSQL.

PostgreSQL is taken from ``TRACEFORGE_TEST_PG`` (default ``postgresql://postgres@127.0.0.1:5432/test``);
each test gets a fresh schema that is dropped afterwards. When the server is unreachable the
PostgreSQL variants are skipped with the reason.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pytest

from traceforge.workers.jobs import JobStore, NewJob
from traceforge.workers.stores import open_store

PG_URL = os.environ.get("TRACEFORGE_TEST_PG", "postgresql://postgres@127.0.0.1:5432/test")
_pg_state: dict = {}


def pg_unreachable() -> str | None:
    """Why PostgreSQL cannot be used, or None (checked once per session)."""
    if "why" not in _pg_state:
        try:
            import psycopg

            psycopg.connect(PG_URL, connect_timeout=3).close()
            _pg_state["why"] = None
        except Exception as e:  # noqa: BLE001 - any failure means skip
            _pg_state["why"] = f"PostgreSQL not reachable at {PG_URL} ({type(e).__name__}: {str(e).strip()[:120]})"
    return _pg_state["why"]


def make_store_url(kind: str, tmp_path: Path) -> str | None:
    if kind == "sqlite":
        return None
    why = pg_unreachable()
    if why:
        pytest.skip(why)
    sep = "&" if "?" in PG_URL else "?"
    return f"{PG_URL}{sep}schema=tf_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"


@pytest.fixture(params=["sqlite", "postgres"])
def store_url(request, tmp_path):
    """``(data_dir, db_url)`` for a fresh store; the PostgreSQL schema is dropped afterwards."""
    url = make_store_url(request.param, tmp_path)
    yield tmp_path, url
    if url is not None:
        s = open_store(tmp_path, url, init=False)
        s.drop_schema()  # type: ignore[attr-defined]


@pytest.fixture
def store(store_url) -> JobStore:
    data, url = store_url
    s = open_store(data, url)
    yield s
    s.close()


@pytest.fixture
def new_job():
    """Factory for :class:`NewJob` with sensible defaults."""

    def make(owner: str = "alice", **kw) -> NewJob:
        d = dict(id=uuid.uuid4().hex, owner=owner, input_path="jobs/x/input/clip.mp4", input_name="clip.mp4",
                 input_bytes=10, video_id="clip")
        d.update(kw)
        return NewJob(**d)

    return make


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory) -> Path:
    """Small synthetic clips: ``clip.mp4`` (32 frames) and ``long.mp4`` (96 frames), 160x120."""
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    d = tmp_path_factory.mktemp("queue_clips")
    seq = render(SceneSpec(width=160, height=120, n_frames=96, camera="orbit", object_motion=[(4, 40)], seed=2))
    write_video(d / "long.mp4", seq.rgb, seq.fps)
    write_video(d / "clip.mp4", seq.rgb[:32], seq.fps)
    return d


@pytest.fixture
def fast_cfg(tmp_path_factory):
    """A worker config with fixed 16-frame chunks (fast)."""
    import json

    p = tmp_path_factory.mktemp("cfg") / "fast.json"
    p.write_text(json.dumps({"chunk": {"method": "fixed", "window": 16}}))
    return p
