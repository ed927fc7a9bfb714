"""Connection plumbing of the SQL job stores on SQLAlchemy Core: the engine (its pool), explicit
write transactions, the database clock, and schema migrations.

Statements are SQLAlchemy Core expressions over the tables of :mod:`traceforge.workers.schema`, so each dialect
renders its own placeholders, types and row locks (``with_for_update`` is a no-op on SQLite, whose
write transaction already serialises writers). Connections run in autocommit mode and the store
opens its transactions itself: SQLite takes the database write lock up front (``BEGIN IMMEDIATE``),
so a read-check-write sequence such as a claim or a lease-fenced publish cannot interleave with
another writer; PostgreSQL uses ``BEGIN`` plus row locks.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import literal_column, select
from sqlalchemy.engine import Connection, Engine

from . import schema


class SqlBase:
    """Engine, transactions and the clock; the queue itself is :class:`traceforge.workers.sqlstore.SqlJobStore`."""

    NOW_SQL: str = ""  # SQL expression: the database clock in Unix seconds
    BEGIN: str = "BEGIN"

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        # Every lease time comes from the database's clock, so machines' clocks need not agree.
        self.now = literal_column(self.NOW_SQL)

    def _begin(self, conn: Connection) -> None:
        conn.exec_driver_sql(self.BEGIN)

    @contextmanager
    def _tx(self) -> Iterator[Connection]:
        """A write transaction; commits on success, rolls back on any exception."""
        with self.engine.connect() as conn:
            self._begin(conn)
            try:
                yield conn
            except BaseException:
                conn.exec_driver_sql("ROLLBACK")
                raise
            conn.exec_driver_sql("COMMIT")

    def _rows(self, stmt: Any) -> list[dict[str, Any]]:
        """A read outside any write transaction (never takes SQLite's write lock)."""
        with self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(stmt).mappings()]

    def close(self) -> None:
        self.engine.dispose()

    def ping(self) -> None:
        self._rows(select(literal_column("1").label("ok")))

    def init_schema(self) -> None:
        """Create or upgrade the tables (:func:`traceforge.workers.schema.migrate`); safe from many processes."""
        with self.engine.connect() as conn:
            schema.migrate(conn, self._begin, self._lock_for_ddl)

    def _lock_for_ddl(self, c: Connection) -> None:
        """Serialise concurrent schema changes (PostgreSQL); SQLite's BEGIN IMMEDIATE already does."""


def one(conn: Connection, stmt: Any) -> dict[str, Any] | None:
    row = conn.execute(stmt).mappings().first()
    return dict(row) if row is not None else None


def all_rows(conn: Connection, stmt: Any) -> list[dict[str, Any]]:
    return [dict(r) for r in conn.execute(stmt).mappings()]
