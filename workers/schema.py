"""The job store's tables (SQLAlchemy Core, one definition for SQLite and PostgreSQL) and its
versioned migrations.

The schema has a version, kept in ``schema_version``. :func:`migrate` brings any database to
:data:`VERSION`, one numbered step after another in a single transaction (all or nothing) that holds
the store's schema lock (SQLite's write lock; a PostgreSQL advisory lock), so processes that start
together take turns and a step never runs twice:

* a new database gets today's tables in one go and is stamped with the latest version;
* a database made before versioning (it has ``jobs`` but no ``schema_version``) is version 1,
  the schema TraceForge shipped until then, and is upgraded from there.

A new column or table is a new entry in :data:`MIGRATIONS` plus the change to the tables below;
``tests/workers/test_queue_migrations.py`` upgrades a version-1 database with a job in every state.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sqlalchemy import (BigInteger, Column, Float, Index, Integer, MetaData, Table, Text, UniqueConstraint,
                        inspect, text)
from sqlalchemy.engine import Connection

log = logging.getLogger(__name__)

metadata = MetaData()
# Surrogate keys: BIGINT identity on PostgreSQL, SQLite's INTEGER PRIMARY KEY AUTOINCREMENT.
_SEQ = BigInteger().with_variant(Integer, "sqlite")
_SIZE = BigInteger().with_variant(Integer, "sqlite")

jobs = Table(
    "jobs", metadata,
    Column("seq", _SEQ, primary_key=True, autoincrement=True),
    Column("id", Text, nullable=False, unique=True),
    Column("owner", Text, nullable=False),
    Column("status", Text, nullable=False),
    Column("created_at", Float, nullable=False),
    Column("started_at", Float),
    Column("finished_at", Float),
    Column("input_path", Text, nullable=False),
    Column("input_name", Text, nullable=False),
    Column("input_bytes", _SIZE, nullable=False, server_default="0"),
    Column("uploaded", Integer, nullable=False, server_default="1"),
    Column("video_id", Text, nullable=False),
    Column("options", Text, nullable=False, server_default="{}"),
    Column("batch", Text),
    Column("idem_key", Text),
    Column("idem_hash", Text),
    Column("attempts", Integer, nullable=False, server_default="0"),
    Column("max_attempts", Integer, nullable=False),
    Column("not_before", Float, nullable=False),
    Column("lease_token", Text),
    Column("lease_expires", Float),
    Column("worker_id", Text),
    Column("worker_host", Text),
    Column("worker_pid", Integer),
    Column("progress", Float, nullable=False, server_default="0"),
    Column("stage", Text),
    Column("error", Text),
    Column("chunks", Integer, nullable=False, server_default="0"),
    Column("chunks_3d", Integer, nullable=False, server_default="0"),
    Column("chunks_2d", Integer, nullable=False, server_default="0"),
    Column("result_attempt", Integer),
    Column("claims", Integer, nullable=False, server_default="0"),  # version 2
    Column("triplets", Integer, nullable=False, server_default="0"),  # version 3
    Column("triplets_3d", Integer, nullable=False, server_default="0"),
    Column("triplets_2d", Integer, nullable=False, server_default="0"),
    UniqueConstraint("owner", "idem_key", name="jobs_idem"),
    sqlite_autoincrement=True,
)
Index("jobs_queue", jobs.c.status, jobs.c.seq)
Index("jobs_owner", jobs.c.owner, jobs.c.seq)
Index("jobs_batch", jobs.c.batch)

job_events = Table(
    "job_events", metadata,
    Column("seq", _SEQ, primary_key=True, autoincrement=True),
    Column("job_id", Text, nullable=False),
    Column("at", Float, nullable=False),
    Column("attempt", Integer),
    Column("kind", Text, nullable=False),
    Column("detail", Text),
    sqlite_autoincrement=True,
)
Index("job_events_job", job_events.c.job_id, job_events.c.seq)

counters = Table("counters", metadata, Column("name", Text, primary_key=True), Column("value", Float, nullable=False))

api_tokens = Table(
    "api_tokens", metadata,
    Column("hash", Text, primary_key=True),
    Column("owner", Text, nullable=False),
    Column("created_at", Float, nullable=False),
)

schema_version = Table("schema_version", metadata, Column("version", Integer, nullable=False))


def _v2_claims(c: Connection) -> None:
    """``jobs.claims``: how many times each job was claimed, counting across ``:retry`` (which resets
    ``attempts``); it numbers attempt folders so that none is ever reused. Backfilled from the audit
    trail's ``claimed`` events."""
    c.execute(text("ALTER TABLE jobs ADD COLUMN claims INTEGER NOT NULL DEFAULT 0"))
    c.execute(text("UPDATE jobs SET claims = (SELECT COUNT(*) FROM job_events e "
                   "WHERE e.job_id = jobs.id AND e.kind = 'claimed')"))


def _v3_triplets(c: Connection) -> None:
    """``jobs.triplets``, ``triplets_3d``, ``triplets_2d``: a chunk has one triplet per query frame
    (storage contract v2); jobs that ended before count 0 until they run again."""
    for col in ("triplets", "triplets_3d", "triplets_2d"):
        c.execute(text(f"ALTER TABLE jobs ADD COLUMN {col} INTEGER NOT NULL DEFAULT 0"))


# MIGRATIONS[i] takes a database from version i + 1 to i + 2.
MIGRATIONS: list[Callable[[Connection], None]] = [_v2_claims, _v3_triplets]
VERSION = len(MIGRATIONS) + 1


def current_version(c: Connection) -> int | None:
    """The database's schema version; None for an empty database."""
    names = set(inspect(c).get_table_names())
    if "schema_version" in names:
        return int(c.execute(schema_version.select()).scalar_one())
    return 1 if "jobs" in names else None


def migrate(c: Connection, begin: Callable[[Connection], None], lock: Callable[[Connection], None]) -> int:
    """Bring the database behind ``c`` (a connection in autocommit mode) to :data:`VERSION`.

    ``begin`` opens a write transaction the way the store does; ``lock`` takes the schema lock inside it.
    Returns the version found before migrating (0 for a new database).
    """
    begin(c)
    try:
        lock(c)
        found = current_version(c)
        if found is None:
            metadata.create_all(c)
            c.execute(schema_version.insert().values(version=VERSION))
        else:
            if found > VERSION:
                raise RuntimeError(f"the job store's schema is version {found}, newer than this TraceForge "
                                   f"understands ({VERSION}): upgrade TraceForge on this machine")
            if found < VERSION and "schema_version" not in inspect(c).get_table_names():
                schema_version.create(c)
                c.execute(schema_version.insert().values(version=found))
            for step in range(found, VERSION):
                log.info("job store: migrating schema %d -> %d (%s)", step, step + 1, MIGRATIONS[step - 1].__name__)
                MIGRATIONS[step - 1](c)
                c.execute(schema_version.update().values(version=step + 1))
        c.exec_driver_sql("COMMIT")
    except BaseException:
        c.exec_driver_sql("ROLLBACK")
        raise
    return found or 0
