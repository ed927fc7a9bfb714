"""Connection plumbing of the SQL job stores: a small connection pool, transactions, and a cursor
that speaks the stores' SQL dialect.

Statements are written once with ``?`` placeholders and ``{now}`` for the database clock (so every
machine measures leases on the same clock); a dialect (class attributes) rewrites both, and
``{for_update}`` / ``{skip_locked}`` become row locks where the database has them.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class SqlBase:
    """Pool, transactions and dialect rewriting; the queue itself is :class:`workers.sqlstore.SqlJobStore`."""

    NOW: str = ""  # SQL expression: the database clock in Unix seconds
    BEGIN: str = "BEGIN"
    FOR_UPDATE: str = ""  # row lock for read-then-write
    SKIP_LOCKED: str = ""  # row lock for claimers
    PLACEHOLDER: str = "?"
    MAX_POOL = 8

    def __init__(self) -> None:
        self._pool: list[Any] = []
        self._pool_lock = threading.Lock()
        self._sql_cache: dict[str, str] = {}

    # -- plumbing --
    def _connect(self) -> Any:
        raise NotImplementedError

    def _ddl(self) -> list[str]:
        raise NotImplementedError

    def _sql(self, sql: str) -> str:
        out = self._sql_cache.get(sql)
        if out is None:
            out = sql.replace("{now}", self.NOW).replace("{for_update}", self.FOR_UPDATE)
            out = out.replace("{skip_locked}", self.SKIP_LOCKED).replace("?", self.PLACEHOLDER)
            self._sql_cache[sql] = out
        return out

    @contextmanager
    def _conn(self) -> Iterator[Any]:
        with self._pool_lock:
            conn = self._pool.pop() if self._pool else None
        if conn is None:
            conn = self._connect()
        ok = False
        try:
            yield conn
            ok = True
        finally:
            # A connection that saw an error may be broken (server restart): do not pool it.
            if ok:
                with self._pool_lock:
                    if len(self._pool) < self.MAX_POOL:
                        self._pool.append(conn)
                        conn = None
            if conn is not None:
                try:
                    conn.close()
                except Exception:  # noqa: BLE001 - closing a dead connection
                    pass

    @contextmanager
    def _tx(self) -> Iterator["SqlCursor"]:
        """A write transaction; commits on success, rolls back on any exception."""
        with self._conn() as conn:
            cur = conn.cursor()
            cur.execute(self.BEGIN)
            try:
                yield SqlCursor(self, cur)
            except BaseException:
                cur.execute("ROLLBACK")
                raise
            cur.execute("COMMIT")

    def _query(self, sql: str, params: tuple = ()) -> list[dict[str, Any]]:
        with self._conn() as conn:
            return SqlCursor(self, conn.cursor()).all(sql, params)

    def close(self) -> None:
        with self._pool_lock:
            pool, self._pool = self._pool, []
        for c in pool:
            c.close()

    def ping(self) -> None:
        self._query("SELECT 1 AS ok")

    # Columns added after a store's first release: a database created before them gets them here.
    ADDED_COLUMNS = (("jobs", "triplets", "INTEGER NOT NULL DEFAULT 0"),
                     ("jobs", "triplets_3d", "INTEGER NOT NULL DEFAULT 0"),
                     ("jobs", "triplets_2d", "INTEGER NOT NULL DEFAULT 0"))

    def init_schema(self) -> None:
        with self._tx() as c:
            self._lock_for_ddl(c)
            for stmt in self._ddl():
                c.run(stmt)
            for table, col, decl in self.ADDED_COLUMNS:
                c.run(f"SELECT * FROM {table} WHERE 1 = 0")
                if col not in {d[0] for d in c.cur.description}:
                    c.run(f"ALTER TABLE {table} ADD COLUMN {col} {decl}")

    def _lock_for_ddl(self, c: "SqlCursor") -> None:
        """Serialise concurrent schema creation (PostgreSQL); SQLite's BEGIN IMMEDIATE already does."""

    # -- submitters and the API --

class SqlCursor:
    """A DB-API cursor that speaks the store's SQL (placeholders, ``{now}``) and returns dicts."""

    def __init__(self, store: SqlBase, cur: Any):
        self.store = store
        self.cur = cur

    def run(self, sql: str, params: tuple = ()) -> int:
        self.cur.execute(self.store._sql(sql), params)
        return self.cur.rowcount

    def all(self, sql: str, params: tuple = ()) -> list[dict[str, Any]]:
        self.cur.execute(self.store._sql(sql), params)
        cols = [d[0] for d in self.cur.description]
        return [dict(zip(cols, r)) for r in self.cur.fetchall()]

    def one(self, sql: str, params: tuple = ()) -> dict[str, Any] | None:
        rows = self.all(sql, params)
        return rows[0] if rows else None
