"""PostgreSQL job store (psycopg 3 through SQLAlchemy): for many API and worker processes on many machines.

The same queries as SQLite (:mod:`traceforge.workers.sqlstore`); claimers lock the row they take with
``FOR UPDATE SKIP LOCKED`` so concurrent workers never wait on, or take, each other's job. Times
come from the server's clock, so worker machines' clocks need not agree.

``?schema=NAME`` in the URL keeps the tables in their own schema (created if missing); tests use a
fresh schema per run and drop it afterwards.
"""

from __future__ import annotations

import re
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from sqlalchemy import create_engine, event
from sqlalchemy.dialects.postgresql import insert as pg_insert

from .sqlstore import SqlJobStore

CONNECT_TIMEOUT_S = 10
POOL_SIZE = 8
_SCHEMA_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,62}$")


def split_schema(url: str) -> tuple[str, str | None]:
    """``(url without ?schema=, schema)``."""
    parts = urlsplit(url)
    query = parse_qsl(parts.query, keep_blank_values=True)
    schema = next((v for k, v in query if k == "schema"), None)
    rest = [(k, v) for k, v in query if k != "schema"]
    if schema is not None and not _SCHEMA_RE.match(schema):
        raise ValueError(f"invalid schema name {schema!r} in the database URL")
    return urlunsplit(parts._replace(query=urlencode(rest))), schema


def _sqlalchemy_url(url: str) -> str:
    """``postgresql://`` or ``postgres://`` -> SQLAlchemy's name for the psycopg 3 driver."""
    return "postgresql+psycopg://" + url.split("://", 1)[1]


class PostgresJobStore(SqlJobStore):
    """Job store in a PostgreSQL database."""

    NOW_SQL = "(extract(epoch from clock_timestamp())::float8)"
    BEGIN = "BEGIN"

    def __init__(self, url: str):
        import psycopg  # noqa: F401 - imported here so SQLite-only installs never need it

        self.url, self.schema = split_schema(url)
        # pool_pre_ping: a connection the server dropped (restart, idle timeout) is replaced, not used.
        engine = create_engine(_sqlalchemy_url(self.url), isolation_level="AUTOCOMMIT", pool_size=POOL_SIZE,
                               max_overflow=POOL_SIZE, pool_pre_ping=True,
                               connect_args={"connect_timeout": CONNECT_TIMEOUT_S})
        if self.schema:
            schema = self.schema

            @event.listens_for(engine, "connect")
            def _search_path(dbapi_conn, _record) -> None:
                # Resolved lazily by the server, so it may name a schema init_schema creates later.
                with dbapi_conn.cursor() as cur:
                    cur.execute(f'SET search_path TO "{schema}"')

        super().__init__(engine)

    def _insert(self, table):
        return pg_insert(table)

    def _lock_for_ddl(self, c) -> None:
        # Creating or upgrading tables races between processes starting together; a
        # transaction-scoped advisory lock makes them take turns.
        c.exec_driver_sql("SELECT pg_advisory_xact_lock(7461726)")
        if self.schema:
            c.exec_driver_sql(f'CREATE SCHEMA IF NOT EXISTS "{self.schema}"')

    def drop_schema(self) -> None:
        """Drop this store's schema and everything in it (tests)."""
        if not self.schema:
            raise ValueError("refusing to drop tables without a dedicated schema")
        self.close()
        with create_engine(_sqlalchemy_url(self.url), isolation_level="AUTOCOMMIT").connect() as conn:
            conn.exec_driver_sql(f'DROP SCHEMA IF EXISTS "{self.schema}" CASCADE')

    def __repr__(self) -> str:
        return f"PostgresJobStore(schema={self.schema!r})"
