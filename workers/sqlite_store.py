"""SQLite job store: the embedded default, one file ``DATA/traceforge.db``, no server.

WAL journaling lets readers (the API) run while a writer commits; a generous busy timeout makes
concurrent writers (API, several local workers) wait for the write lock instead of failing.
``synchronous=NORMAL`` is durable against process crashes; after a power cut the last commits may be
lost, which at-least-once delivery already tolerates (a job may run again). SQLite must sit on a
local disk: its locking is not reliable on network file systems, so a multi-machine set-up uses
PostgreSQL.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from .sqlstore import SqlJobStore

BUSY_TIMEOUT_MS = 30_000

DDL = """
CREATE TABLE IF NOT EXISTS jobs (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  id TEXT NOT NULL UNIQUE,
  owner TEXT NOT NULL,
  status TEXT NOT NULL,
  created_at REAL NOT NULL,
  started_at REAL,
  finished_at REAL,
  input_path TEXT NOT NULL,
  input_name TEXT NOT NULL,
  input_bytes INTEGER NOT NULL DEFAULT 0,
  uploaded INTEGER NOT NULL DEFAULT 1,
  video_id TEXT NOT NULL,
  options TEXT NOT NULL DEFAULT '{}',
  batch TEXT,
  idem_key TEXT,
  idem_hash TEXT,
  attempts INTEGER NOT NULL DEFAULT 0,
  max_attempts INTEGER NOT NULL,
  not_before REAL NOT NULL,
  lease_token TEXT,
  lease_expires REAL,
  worker_id TEXT,
  worker_host TEXT,
  worker_pid INTEGER,
  progress REAL NOT NULL DEFAULT 0,
  stage TEXT,
  error TEXT,
  chunks INTEGER NOT NULL DEFAULT 0,
  chunks_3d INTEGER NOT NULL DEFAULT 0,
  chunks_2d INTEGER NOT NULL DEFAULT 0,
  triplets INTEGER NOT NULL DEFAULT 0,
  triplets_3d INTEGER NOT NULL DEFAULT 0,
  triplets_2d INTEGER NOT NULL DEFAULT 0,
  result_attempt INTEGER
);
CREATE UNIQUE INDEX IF NOT EXISTS jobs_idem ON jobs (owner, idem_key);
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, seq);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq);
CREATE INDEX IF NOT EXISTS jobs_batch ON jobs (batch);
CREATE TABLE IF NOT EXISTS job_events (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  job_id TEXT NOT NULL,
  at REAL NOT NULL,
  attempt INTEGER,
  kind TEXT NOT NULL,
  detail TEXT
);
CREATE INDEX IF NOT EXISTS job_events_job ON job_events (job_id, seq);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value REAL NOT NULL);
CREATE TABLE IF NOT EXISTS api_tokens (hash TEXT PRIMARY KEY, owner TEXT NOT NULL, created_at REAL NOT NULL);
"""


class SqliteJobStore(SqlJobStore):
    """Job store in one SQLite file (stdlib ``sqlite3``)."""

    # julianday('now') has millisecond resolution; this is Unix seconds like PostgreSQL's epoch.
    NOW = "((julianday('now') - 2440587.5) * 86400.0)"
    BEGIN = "BEGIN IMMEDIATE"

    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)
        conn = self._connect()
        try:
            # WAL is a property of the file: set once, every later connection uses it.
            conn.execute("PRAGMA journal_mode=WAL")
        finally:
            conn.close()

    def _connect(self) -> sqlite3.Connection:
        # isolation_level=None: we issue BEGIN/COMMIT ourselves; check_same_thread=False because
        # the pool hands a connection to one thread at a time, never to two at once.
        conn = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None,
                               check_same_thread=False)
        conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        conn.execute("PRAGMA synchronous=NORMAL")
        return conn

    def _ddl(self) -> list[str]:
        return [s.strip() for s in DDL.split(";") if s.strip()]

    def __repr__(self) -> str:
        return f"SqliteJobStore({str(self.path)!r})"
