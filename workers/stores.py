"""Opening a job store from a URL: the factory, kept apart from the model and interface in
:mod:`traceforge.workers.jobs` so that the stores (which import :mod:`traceforge.workers.jobs`) are never imported by it."""

from __future__ import annotations

from pathlib import Path

from .jobs import DB_FILE, JobStore


def open_store(data_dir: Path | str, db_url: str | None = None, init: bool = True) -> JobStore:
    """The store for ``db_url`` (``postgresql://...``), or SQLite at ``DATA/traceforge.db``.

    ``sqlite:///path/file.db`` selects another SQLite file. A PostgreSQL URL may carry
    ``?schema=NAME`` to keep TraceForge's tables in their own schema.
    """
    if db_url and db_url.startswith(("postgresql://", "postgres://")):
        from .pg_store import PostgresJobStore

        store: JobStore = PostgresJobStore(db_url)
    else:
        from .sqlite_store import SqliteJobStore

        if db_url and db_url.startswith("sqlite:///"):
            path = Path(db_url[len("sqlite:///"):])
        elif db_url:
            raise ValueError(f"unsupported --db URL {db_url!r}: use postgresql://... or sqlite:///path")
        else:
            path = Path(data_dir) / DB_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        store = SqliteJobStore(path)
    if init:
        store.init_schema()
    return store
