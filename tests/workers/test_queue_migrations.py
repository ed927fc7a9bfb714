"""Upgrading a job store made by the schema TraceForge shipped before versioned migrations (version 1,
``legacy_schema_v1.sql`` as it was), on SQLite and PostgreSQL, with a job in every state: nothing is
lost, the new column is backfilled, and a worker carries on with the queued and retried jobs."""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

from sqlalchemy import create_engine

from traceforge.workers import schema
from traceforge.workers.jobs import CANCELED, FAILED, QUEUED, RUNNING, SUCCEEDED, WorkerInfo
from traceforge.workers.stores import open_store
from traceforge.workers.layout import JobPaths
from traceforge.workers.pg_store import _sqlalchemy_url, split_schema
from traceforge.workers.settings import WorkerSettings
from traceforge.workers.worker import Worker

LEGACY = (Path(__file__).with_name("legacy_schema_v1.sql")).read_text()
STATES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED)


def _legacy_ddl(url: str | None) -> list[str]:
    ddl = LEGACY
    if url:  # how version 1 made PostgreSQL's tables from the SQLite DDL
        ddl = ddl.replace("INTEGER PRIMARY KEY AUTOINCREMENT", "BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY")
        ddl = ddl.replace(" REAL", " DOUBLE PRECISION").replace("input_bytes INTEGER", "input_bytes BIGINT")
    return [s.strip() for s in ddl.split(";") if s.strip()]


def _make_v1(data: Path, url: str | None, clip: Path) -> dict[str, dict]:
    """A version-1 database with one job per state (and its audit trail), written with plain SQL."""
    if url:
        base, sch = split_schema(url)
        engine = create_engine(_sqlalchemy_url(base), isolation_level="AUTOCOMMIT")
    else:
        engine = create_engine(f"sqlite:///{data / 'traceforge.db'}", isolation_level="AUTOCOMMIT")
        sch = None
    now = time.time()
    made = {}
    with engine.connect() as c:
        if sch:
            c.exec_driver_sql(f'CREATE SCHEMA "{sch}"')
            c.exec_driver_sql(f'SET search_path TO "{sch}"')
        for stmt in _legacy_ddl(url):
            c.exec_driver_sql(stmt)
        for i, state in enumerate(STATES):
            jid = uuid.uuid4().hex
            attempts = {QUEUED: 0, RUNNING: 1, SUCCEEDED: 1, FAILED: 3, CANCELED: 1}[state]
            row = dict(id=jid, owner="alice", status=state, created_at=now - 100 + i, input_path=str(clip),
                       input_name="clip.mp4", input_bytes=clip.stat().st_size, uploaded=0, video_id="clip",
                       options=json.dumps({"pose": "auto"}), attempts=attempts, max_attempts=3, not_before=now - 50,
                       lease_token="tok" if state == RUNNING else None,
                       lease_expires=now - 1 if state == RUNNING else None,  # its worker died before the upgrade
                       error="boom" if state == FAILED else None, chunks=2 if state == SUCCEEDED else 0)
            cols = ", ".join(row)
            c.exec_driver_sql(f"INSERT INTO jobs ({cols}) VALUES ({', '.join(['%s' if url else '?'] * len(row))})",
                              tuple(row.values()))
            for n in range(attempts):
                c.exec_driver_sql("INSERT INTO job_events (job_id, at, attempt, kind, detail) VALUES "
                                  f"({', '.join(['%s' if url else '?'] * 5)})", (jid, now - 90 + n, n + 1, "claimed", "w"))
            made[state] = row
        c.exec_driver_sql("INSERT INTO counters (name, value) VALUES ('jobs_succeeded', 1)")
        c.exec_driver_sql("INSERT INTO api_tokens (hash, owner, created_at) VALUES ('h', 'alice', 1)")
    engine.dispose()
    return made


def test_upgrade_from_version_1_keeps_every_job_and_the_worker_carries_on(store_url, clip_dir, fast_cfg):
    data, url = store_url
    made = _make_v1(data, url, clip_dir / "clip.mp4")
    store = open_store(data, url)  # migrates
    try:
        with store.engine.connect() as c:
            assert schema.current_version(c) == schema.VERSION
        for state, row in made.items():
            job = store.get_job(row["id"])
            assert job is not None and job.status == state and job.attempts == row["attempts"], (state, job)
            assert job.options == {"pose": "auto"} and job.input_path == row["input_path"]
            assert job.claims == row["attempts"]  # backfilled from the audit trail
            assert [e["kind"] for e in store.events(job.id)] == ["claimed"] * row["attempts"]
        assert store.counters()["jobs_succeeded"] == 1 and store.token_owner("h") == "alice"
        assert open_store(data, url).get_job(made[QUEUED]["id"]).status == QUEUED  # a second open: no-op

        # The worker carries on: the dead worker's job is re-queued, then both queued jobs run.
        s = WorkerSettings(data_dir=data, db_url=url, config_path=fast_cfg, lease_s=5, heartbeat_s=1, poll_s=0.05,
                           exit_when_idle=True, worker_id="w-upgrade")
        assert Worker(s, store).run() == 2
        for state in (QUEUED, RUNNING):
            job = store.get_job(made[state]["id"])
            assert job.status == SUCCEEDED and JobPaths(data, job.id).archive.is_file(), job
        assert store.get_job(made[RUNNING]["id"]).claims == 2  # its folder was attempts/2, not a reused 1

        # A retried job keeps counting claims from where version 1 left them.
        store.retry(made[FAILED]["id"])
        got = store.claim(WorkerInfo("w", "h", 1), 30)
        assert got.id == made[FAILED]["id"] and got.attempts == 1 and got.claims == 4
    finally:
        store.close()
