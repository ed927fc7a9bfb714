"""Concurrent claimers (threads with their own connections, and separate processes) never get the
same job, and together they drain the queue."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from collections import Counter

from traceforge.workers.jobs import WorkerInfo
from traceforge.workers.stores import open_store

N_JOBS = 60


def _drain(data: str, url: str | None, name: str, out, go) -> None:
    """Claim until the queue is empty, finishing each job; report the claimed ids."""
    store = open_store(data, url, init=False)
    store.ping()  # connect before the start signal
    go.wait(60)
    got = []
    while True:
        job = store.claim(WorkerInfo(name, "h", 0), 30)
        if job is None:
            break
        got.append(job.id)
        time.sleep(0.002)  # a little work, so claimers interleave
        assert store.succeed(job.id, job.lease_token, {}, lambda: None)
    store.close()
    out.put((name, got)) if hasattr(out, "put") else out.append((name, got))


def _fill(store, new_job) -> set[str]:
    return {store.create_job(new_job())[0].id for _ in range(N_JOBS)}


def _check(results, ids) -> None:
    claimed = Counter(i for _, got in results for i in got)
    assert set(claimed) == ids, "some jobs were never claimed"
    dup = [i for i, n in claimed.items() if n > 1]
    assert not dup, f"{len(dup)} job(s) claimed twice"
    assert sum(1 for _, got in results if got) >= 2, "only one claimer ever won; the test proves nothing"


def test_threads_never_share_a_job(store_url, store, new_job):
    data, url = store_url
    ids = _fill(store, new_job)
    results: list = []
    go = threading.Event()
    threads = [threading.Thread(target=_drain, args=(str(data), url, f"t{i}", results, go)) for i in range(6)]
    for t in threads:
        t.start()
    go.set()
    for t in threads:
        t.join(120)
    _check(results, ids)
    assert store.counts()["succeeded"] == N_JOBS


def test_processes_never_share_a_job(store_url, store, new_job):
    data, url = store_url
    ids = _fill(store, new_job)
    ctx = mp.get_context("spawn")
    q, go = ctx.Queue(), ctx.Event()
    procs = [ctx.Process(target=_drain, args=(str(data), url, f"p{i}", q, go)) for i in range(3)]
    for p in procs:
        p.start()
    time.sleep(1.0)  # let every process import and connect
    go.set()
    results = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    _check(results, ids)
