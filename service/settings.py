"""Settings of the API process."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from traceforge.env import env_value
from traceforge.workers.jobs import DEFAULT_MAX_ATTEMPTS

DEFAULT_MAX_UPLOAD_MB = 2048.0
DEFAULT_UPLOAD_IDLE_S = 30.0
DEFAULT_HEADER_TIMEOUT_S = 10.0
DEFAULT_LIMIT_CONCURRENCY = 1000


@dataclass
class ServiceSettings:
    """What the API needs to know; ``serve`` builds it from its flags and the environment."""

    data_dir: Path
    db_url: str | None = None
    store_url: str | None = None
    """Object storage for inputs and results (``--store s3://bucket/prefix``); None: under ``data_dir``."""
    max_upload_bytes: int = int(DEFAULT_MAX_UPLOAD_MB * 2**20)
    """Largest accepted upload (the file part); larger ones get 413."""
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    """Attempts a new job may use before it is failed."""
    upload_idle_s: float = DEFAULT_UPLOAD_IDLE_S
    """An upload whose body sends nothing for this long is abandoned (400 ``RequestTimeout``)."""
    max_options_bytes: int = 64 * 1024
    """Largest accepted ``options`` form field."""
    default_page_size: int = 50
    max_page_size: int = 200
    threads: int = 8
    """Threads that run blocking request work (store queries, file moves)."""
    requeue_every_s: float = 2.0
    """How often the API re-queues jobs whose lease expired, so status is right even with no worker."""
    api_tokens_env: str | None = None
    """``owner:token,owner:token`` (normally from ``TRACEFORGE_API_TOKENS``)."""

    @classmethod
    def from_env(cls, data_dir: Path, db_url: str | None = None, **kw: object) -> "ServiceSettings":
        s = cls(data_dir=Path(data_dir), db_url=db_url, **kw)  # type: ignore[arg-type]
        if s.api_tokens_env is None:
            s.api_tokens_env = env_value("TRACEFORGE_API_TOKENS", str, "")
        return s
