"""SQLite job store: the embedded default, one file ``DATA/traceforge.db``, no server.

WAL journaling lets readers (the API) run while a writer commits; a generous busy timeout makes
concurrent writers (API, several local workers) wait for the write lock instead of failing.
``synchronous=NORMAL`` is durable against process crashes; after a power cut the last commits may be
lost, which at-least-once delivery already tolerates (a job may run again). SQLite must sit on a
local disk: its locking is not reliable on network file systems, so a multi-machine set-up uses
PostgreSQL.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import create_engine, event
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.pool import QueuePool

from .sqlstore import SqlJobStore

BUSY_TIMEOUT_MS = 30_000
POOL_SIZE = 8


class SqliteJobStore(SqlJobStore):
    """Job store in one SQLite file (stdlib ``sqlite3`` through SQLAlchemy)."""

    # julianday('now') has millisecond resolution; this is Unix seconds like PostgreSQL's epoch.
    NOW_SQL = "((julianday('now') - 2440587.5) * 86400.0)"
    BEGIN = "BEGIN IMMEDIATE"  # the write lock up front: read-check-write never interleaves

    def __init__(self, path: Path):
        self.path = Path(path)
        # isolation_level AUTOCOMMIT: the driver issues no BEGIN of its own, the store does;
        # check_same_thread=False because the pool hands a connection to one thread at a time.
        engine = create_engine(f"sqlite:///{self.path}", isolation_level="AUTOCOMMIT", poolclass=QueuePool,
                               pool_size=POOL_SIZE, max_overflow=POOL_SIZE,
                               connect_args={"timeout": BUSY_TIMEOUT_MS / 1000, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record) -> None:
            cur = dbapi_conn.cursor()
            cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        super().__init__(engine)
        with engine.connect() as conn:
            # WAL is a property of the file: set once, every later connection uses it.
            conn.exec_driver_sql("PRAGMA journal_mode=WAL")

    def _insert(self, table):
        return sqlite_insert(table)

    def __repr__(self) -> str:
        return f"SqliteJobStore({str(self.path)!r})"
