"""The HTTP API (v1). It stores uploads, queues jobs and serves results; workers do the processing.

Routes (all JSON unless noted; errors are ``{"detail": ...}``):

- ``POST /v1/jobs`` multipart ``file`` + optional ``options`` -> 202 job (``Location`` header)
- ``GET /v1/jobs`` (``status``, ``page_size``, ``page_token``), ``GET /v1/jobs/{id}``, ``.../events``
- ``GET /v1/jobs/{id}/archive`` (tar, Range), ``.../manifest``, ``.../chunks/{k}/{file}``
- ``DELETE /v1/jobs/{id}``, ``POST /v1/jobs/{id}:cancel``, ``POST /v1/jobs/{id}:retry``
- ``GET /healthz``, ``GET /metrics`` (open; see :mod:`traceforge.service.metrics`), ``GET /openapi.json`` (open)
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import JSONResponse, Response

from traceforge.workers.jobs import JobStore
from traceforge.workers.stores import open_store
from traceforge.workers.layout import incoming_dir
from traceforge.workers.storage import open_storage

from .auth import Authenticator
from .http_rules import HttpRules
from .metrics import CONTENT_TYPE, render_metrics
from .routes_files import router as files_router
from .routes_jobs import router as jobs_router
from .routes_web import mount_web
from .settings import ServiceSettings

log = logging.getLogger(__name__)

DESCRIPTION = """Upload demonstration videos or ROS 2 MCAP recordings; workers turn each into 3D-trace
training triplets; download them as one WebDataset tar per job. Authenticate with
`Authorization: Bearer <token>` (see `traceforge token create`)."""


def _requeue_loop(store: JobStore, stop: threading.Event, every_s: float) -> None:
    """Re-queue jobs whose worker died even while no worker is polling, so GET shows it."""
    while not stop.wait(every_s):
        try:
            n = store.requeue_expired()
            if n:
                log.info("re-queued %d job(s) whose lease expired", n)
        except Exception as e:  # noqa: BLE001 - a store hiccup must not end the loop
            log.warning("lease check failed: %s", e)


def clean_incoming(data_dir: Path, max_age_s: float = 6 * 3600) -> int:
    """Remove partial uploads an API process left when it died. Only old ones: another API process
    sharing the data folder may be receiving a file right now."""
    n = 0
    now = time.time()
    for p in incoming_dir(data_dir).glob(".*.part"):
        try:
            if now - p.stat().st_mtime > max_age_s:
                p.unlink()
                n += 1
        except OSError:
            pass
    return n


def _answer_store_outages(app: FastAPI) -> None:
    """With ``--store``: a request the object store could not serve (after a few seconds of retries)
    is 503 with one line naming no bucket, key or credential (the log has the URL)."""
    from traceforge.workers.objstore import StoreUnavailable

    @app.exception_handler(StoreUnavailable)
    async def _unavailable(_request, e: StoreUnavailable) -> JSONResponse:
        return JSONResponse({"detail": f"{e}; try again later"}, status_code=503)


def create_app(settings: ServiceSettings, store: JobStore | None = None) -> FastAPI:
    """The ASGI app for ``settings`` (the store is opened here unless given)."""
    store = store or open_store(settings.data_dir, settings.db_url)
    authenticator = Authenticator(store, settings.api_tokens_env)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        import anyio.to_thread

        # Store calls are short; a few threads suffice, and many threads fighting over the GIL
        # turn bursts of requests into long tails.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.threads
        if clean_incoming(settings.data_dir):
            log.info("removed stale partial uploads from %s", incoming_dir(settings.data_dir))
        stop = threading.Event()
        t = threading.Thread(target=_requeue_loop, args=(store, stop, settings.requeue_every_s),
                             name="requeue", daemon=True)
        t.start()
        yield
        stop.set()
        t.join(timeout=5)
        store.close()

    # No /docs or /redoc: FastAPI's pages load Swagger UI / ReDoc from a public CDN, and the service
    # loads nothing from elsewhere (like its web page). /openapi.json stays for any local viewer.
    # redirect_slashes off: Starlette's redirect echoes the Host header (see .http_rules).
    app = FastAPI(title="TraceForge", version="1", description=DESCRIPTION, lifespan=lifespan, docs_url=None,
                  redoc_url=None, redirect_slashes=False)
    app.state.settings = settings
    app.state.store = store
    app.state.auth = authenticator
    app.state.files = open_storage(settings.data_dir, settings.store_url)
    if settings.store_url:
        _answer_store_outages(app)

    @app.get("/healthz", tags=["service"], summary="liveness and store reachability (no auth)",
             responses={503: {"description": "the job store is unreachable"}})
    def healthz() -> JSONResponse:
        try:
            store.ping()
        except Exception as e:  # noqa: BLE001 - report, do not crash
            # The details (host names, driver messages) go to the log, not to an unauthenticated caller.
            log.warning("health check: job store unreachable: %s", e)
            return JSONResponse({"status": "unavailable", "detail": f"job store unreachable ({type(e).__name__})"},
                                status_code=503)
        return JSONResponse({"status": "ok"})

    @app.get("/metrics", tags=["service"], summary="Prometheus metrics (no auth; aggregates only)",
             response_class=Response, responses={200: {"content": {"text/plain": {}}}})
    def metrics() -> Response:
        return Response(render_metrics(store), media_type=CONTENT_TYPE)

    app.include_router(jobs_router)
    app.include_router(files_router)
    mount_web(app)  # the web page at / (open; its API calls carry the token)
    app.add_middleware(HttpRules, router=app.router)
    return app
