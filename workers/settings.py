"""Worker settings, their command-line flags and environment defaults.

Every flag has an environment variable (``TRACEFORGE_LEASE_S`` ...) so a fleet can be configured
without editing command lines; a flag given on the command line wins.
"""

from __future__ import annotations

import argparse
import socket
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from traceforge.env import env_value

from .jobs import DEFAULT_HEARTBEAT_S, DEFAULT_LEASE_S


def _env_float(name: str, default: float) -> float:
    return env_value(name, float, default)


def _env_int(name: str, default: int) -> int:
    return env_value(name, int, default)


@dataclass
class WorkerSettings:
    """How a worker claims and runs jobs."""

    data_dir: Path
    db_url: str | None = None
    store_url: str | None = None
    """Object storage for inputs and results (``s3://bucket/prefix``); None keeps them in ``data_dir``."""
    config_path: Path | None = None
    """Base pipeline config (JSON/TOML); a job's own ``config`` option is merged over it."""
    config_set: tuple[str, ...] = ()
    """``section.key=value`` overrides of the base config (``--set``), applied over ``config_path``."""
    lease_s: float = DEFAULT_LEASE_S
    """A claimed job is re-queued this long after the worker's last heartbeat."""
    heartbeat_s: float = DEFAULT_HEARTBEAT_S
    """Seconds between heartbeats (lease renewals and progress updates)."""
    cancel_check_s: float = 2.0
    """Between heartbeats the worker re-reads the job this often to notice a cancel."""
    cancel_grace_s: float = 10.0
    """A pipeline still running this long after a cancel (it stops only between chunks) makes the
    worker process exit; 0 never does (in-process use, tests)."""
    poll_s: float = 1.0
    """Seconds between claims while the queue is empty."""
    backoff_s: float = 5.0
    """First retry delay after a transient error; doubles per attempt."""
    backoff_max_s: float = 300.0
    """Largest retry delay."""
    max_jobs: int = 0
    """Exit after this many jobs (0: run until stopped)."""
    exit_when_idle: bool = False
    """Exit when no job is runnable (batch use)."""
    parent_pid: int | None = None
    """Exit when this process (the `serve` that started us) is gone."""
    nice: int = 0
    """Lower the worker's CPU priority by this much (``serve`` uses 10 so its API stays responsive)."""
    worker_id: str = field(default_factory=lambda: f"w-{uuid.uuid4().hex[:8]}")
    host: str = field(default_factory=socket.gethostname)

    def __post_init__(self) -> None:
        if self.lease_s <= 0 or self.heartbeat_s <= 0:
            raise ValueError("lease and heartbeat must be positive")
        if self.heartbeat_s >= self.lease_s:
            raise ValueError(f"heartbeat ({self.heartbeat_s} s) must be shorter than the lease ({self.lease_s} s), "
                             "or every job would be re-queued while it runs")


def store_url(raw: str) -> str:
    """``--store``'s value: an object-storage URL naming at least a bucket (``s3://bucket[/prefix]``)."""
    raw = raw.strip()
    proto, sep, rest = raw.partition("://")
    if not sep or not proto.isalnum() or proto == "file" or not rest.strip("/"):
        raise argparse.ArgumentTypeError(f"{raw!r} is not an object-storage URL such as s3://bucket/prefix")
    return raw.rstrip("/")


def add_worker_arguments(p: argparse.ArgumentParser, with_data: bool = True, standalone: bool = False) -> None:
    """Flags of ``traceforge worker`` (``standalone``: also ``--max-jobs``, ``--exit-when-idle``) and of
    ``traceforge serve``, declared once here."""
    if with_data:
        p.add_argument("--data", type=Path, required=True, help="data folder (shared storage with several machines)")
        p.add_argument("--db", default=env_value("TRACEFORGE_DB", str),
                       help="job store URL: postgresql://user@host/db[?schema=NAME] [env TRACEFORGE_DB; "
                            "default: SQLite in DATA]")
        p.add_argument("--store", type=store_url, default=env_value("TRACEFORGE_STORE", str),
                       help="keep inputs and results in object storage, e.g. s3://bucket/prefix (credentials "
                            "and endpoint from the environment: AWS_*, AWS_ENDPOINT_URL); DATA then holds the "
                            "job store and scratch files only [env TRACEFORGE_STORE; default: in DATA]")
    p.add_argument("--config", type=Path, help="base pipeline config for the jobs (JSON or TOML)")
    p.add_argument("--set", dest="config_set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one field of the base config, e.g. --set instructions.model=qwen2.5-vl "
                        "(repeatable; values are JSON when they parse)")
    p.add_argument("--lease-s", type=float, default=_env_float("TRACEFORGE_LEASE_S", DEFAULT_LEASE_S),
                   help="lease length, seconds [env TRACEFORGE_LEASE_S, default %(default)s]")
    p.add_argument("--heartbeat-s", type=float, default=_env_float("TRACEFORGE_HEARTBEAT_S", DEFAULT_HEARTBEAT_S),
                   help="heartbeat interval, seconds [env TRACEFORGE_HEARTBEAT_S, default %(default)s]")
    p.add_argument("--poll-s", type=float, default=_env_float("TRACEFORGE_POLL_S", 1.0),
                   help="idle poll interval, seconds [env TRACEFORGE_POLL_S, default %(default)s]")
    p.add_argument("--cancel-grace-s", type=float, default=_env_float("TRACEFORGE_CANCEL_GRACE_S", 10.0),
                   help="exit the worker if a canceled job's pipeline has not stopped after this long (0: never) "
                        "[env TRACEFORGE_CANCEL_GRACE_S, default %(default)s]")
    p.add_argument("--nice", type=int, default=_env_int("TRACEFORGE_WORKER_NICE", 0),
                   help="lower worker CPU priority by this much [env TRACEFORGE_WORKER_NICE; serve's local "
                        "workers default to 10 so the API stays responsive]")
    p.add_argument("--backoff-s", type=float, default=_env_float("TRACEFORGE_BACKOFF_S", 5.0),
                   help="first retry delay after a transient error [env TRACEFORGE_BACKOFF_S, default %(default)s]")
    if standalone:
        p.add_argument("--max-jobs", type=int, default=0, help="exit after this many jobs (0: never)")
        p.add_argument("--exit-when-idle", action="store_true", help="exit when no job is runnable")


def base_config(s: WorkerSettings):
    """The pipeline config a worker starts each job from: ``--config`` with the ``--set`` items over
    it. Previews are on by default in the service (the web page shows them); a config file that sets
    ``output.previews``, or a job's ``options.config``, decides for itself."""
    from traceforge.config import Config, deep_merge, from_dict, parse_overrides, read_config_dict

    raw = deep_merge(read_config_dict(s.config_path), parse_overrides(s.config_set))
    cfg = from_dict(raw, Config, str(s.config_path or "config"))
    if "previews" not in (raw.get("output") or {}):
        cfg.output.previews = True
    return cfg


def settings_from_args(args: argparse.Namespace) -> WorkerSettings:
    return WorkerSettings(
        data_dir=args.data, db_url=args.db, store_url=getattr(args, "store", None), config_path=args.config,
        config_set=tuple(getattr(args, "config_set", None) or ()), lease_s=args.lease_s,
        heartbeat_s=args.heartbeat_s, poll_s=args.poll_s, backoff_s=args.backoff_s,
        cancel_check_s=min(2.0, args.heartbeat_s), cancel_grace_s=args.cancel_grace_s,
        max_jobs=getattr(args, "max_jobs", 0) or 0, exit_when_idle=getattr(args, "exit_when_idle", False),
        parent_pid=getattr(args, "parent_pid", None), nice=getattr(args, "nice", 0) or 0,
    )


def worker_argv(s: WorkerSettings) -> list[str]:
    """Command-line flags that recreate ``s`` in a child worker process (the database URL travels in
    ``TRACEFORGE_DB`` instead, so a password in it does not show in ``ps``, and the store URL in
    ``TRACEFORGE_STORE`` with it)."""
    argv = ["--data", str(s.data_dir), "--lease-s", str(s.lease_s), "--heartbeat-s", str(s.heartbeat_s),
            "--poll-s", str(s.poll_s), "--backoff-s", str(s.backoff_s), "--cancel-grace-s", str(s.cancel_grace_s)]
    if s.config_path:
        argv += ["--config", str(s.config_path)]
    for item in s.config_set:
        argv += ["--set", item]
    if s.nice:
        argv += ["--nice", str(s.nice)]
    return argv
