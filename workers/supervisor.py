"""Local worker processes for ``traceforge serve``: start N, restart any that dies.

Each worker is a separate ``python -m traceforge.workers`` process, so a crash (or a SIGKILL) in the pipeline
never takes the API down, and its job is recovered by lease expiry. A worker that keeps dying right
after it starts is restarted with a growing delay instead of in a tight loop.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time

from .settings import WorkerSettings, worker_argv

log = logging.getLogger(__name__)

QUICK_DEATH_S = 10.0  # a worker that dies sooner than this after starting counts as crash-looping
MAX_DELAY_S = 30.0
STOP_GRACE_S = 10.0


class LocalWorkers:
    """Keeps ``n`` worker processes alive until :meth:`stop`."""

    def __init__(self, n: int, settings: WorkerSettings, check_s: float = 0.5, verbose: int = 0):
        self.n = n
        self.verbose = verbose
        self.settings = settings
        self.check_s = check_s
        self.procs: list[subprocess.Popen | None] = [None] * n
        self.started_at = [0.0] * n
        self.delay = [0.0] * n
        self.next_start = [0.0] * n
        self.restarts = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._watch, name="worker-supervisor", daemon=True)

    def _spawn(self, i: int) -> None:
        argv = [sys.executable, "-m", "traceforge.workers", *worker_argv(self.settings), "--parent-pid", str(os.getpid())]
        # The children log at the serve command's level: warnings, info (-v), debug (-vv).
        if self.verbose:
            argv.append("-" + "v" * min(self.verbose, 2))
        env = dict(os.environ)
        if self.settings.db_url:
            env["TRACEFORGE_DB"] = self.settings.db_url
        if self.settings.store_url:
            env["TRACEFORGE_STORE"] = self.settings.store_url
        self.procs[i] = subprocess.Popen(argv, env=env)
        self.started_at[i] = time.monotonic()
        log.info("started worker %d (pid %d)", i, self.procs[i].pid)

    def start(self) -> "LocalWorkers":
        with self._lock:
            for i in range(self.n):
                self._spawn(i)
        self._thread.start()
        return self

    def _watch(self) -> None:
        while not self._stop.wait(self.check_s):
            with self._lock:
                if self._stop.is_set():
                    return
                now = time.monotonic()
                for i, p in enumerate(self.procs):
                    if p is not None and p.poll() is None:
                        continue
                    if p is not None:
                        lived = now - self.started_at[i]
                        self.delay[i] = min(MAX_DELAY_S, max(0.5, self.delay[i] * 2)) if lived < QUICK_DEATH_S else 0.0
                        self.next_start[i] = now + self.delay[i]
                        log.warning("worker %d (pid %d) exited with %s after %.1f s; restarting in %.1f s",
                                    i, p.pid, _describe_exit(p.returncode), lived, self.delay[i])
                        self.procs[i] = None
                    if now >= self.next_start[i]:
                        self._spawn(i)
                        self.restarts += 1

    def stop_restarting(self) -> None:
        """Let workers that exit stay down (the server is shutting down)."""
        self._stop.set()

    def stop(self) -> None:
        """SIGTERM every worker (each releases its job), SIGKILL those still alive after a grace period."""
        self._stop.set()
        with self._lock:
            procs = [p for p in self.procs if p is not None]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("worker pid %d did not stop in %.0f s; killing it", p.pid, STOP_GRACE_S)
                p.kill()
                p.wait()
        self._thread.join(timeout=5)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "unknown status"
    if code < 0:
        import signal

        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"code {code}"
