"""Queue semantics, run over both job stores (SQLite and PostgreSQL)."""

from __future__ import annotations

import time

import pytest

from traceforge.workers.jobs import CANCELED, FAILED, QUEUED, RUNNING, SUCCEEDED, IdempotencyConflict, StateError, WorkerInfo

W1 = WorkerInfo("w1", "host-a", 101)
W2 = WorkerInfo("w2", "host-b", 202)


def test_create_and_get(store, new_job):
    job, created = store.create_job(new_job(options={"pose": "auto"}))
    assert created and job.status == QUEUED and job.attempts == 0 and job.max_attempts == 3
    again = store.get_job(job.id)
    assert again.options == {"pose": "auto"} and again.input_name == "clip.mp4" and again.created_at > 0
    assert store.get_job("nope") is None


def test_claim_is_fifo_and_sets_lease(store, new_job):
    a = store.create_job(new_job())[0]
    b = store.create_job(new_job())[0]
    c1 = store.claim(W1, 30)
    assert c1.id == a.id and c1.status == RUNNING and c1.attempts == 1 and c1.lease_token
    assert (c1.worker_id, c1.worker_host, c1.worker_pid) == ("w1", "host-a", 101)
    assert c1.lease_expires - c1.started_at == pytest.approx(30, abs=1)
    c2 = store.claim(W2, 30)
    assert c2.id == b.id and c2.lease_token != c1.lease_token
    assert store.claim(W1, 30) is None


def test_heartbeat_extends_and_records_progress(store, new_job):
    store.create_job(new_job())
    job = store.claim(W1, 0.5)
    assert store.heartbeat(job.id, job.lease_token, 30, progress=0.5, stage="processing", chunks=2)
    got = store.get_job(job.id)
    assert got.progress == 0.5 and got.stage == "processing" and got.chunks == 2
    assert got.lease_expires > job.lease_expires + 20
    assert not store.heartbeat(job.id, "wrong-token", 30)
    time.sleep(0.6)
    assert store.claim(W2, 30) is None  # the heartbeat kept it


def test_expired_lease_is_requeued_and_old_worker_locked_out(store, new_job):
    store.create_job(new_job())
    old = store.claim(W1, 0.2)
    time.sleep(0.35)
    new = store.claim(W2, 30)
    assert new.id == old.id and new.attempts == 2 and new.worker_id == "w2"
    assert "lease expired" in new.error
    published = []
    assert not store.heartbeat(old.id, old.lease_token, 30)
    assert not store.succeed(old.id, old.lease_token, {}, lambda: published.append("old"))
    assert store.fail(old.id, old.lease_token, "boom", retry=True, backoff_s=0) is None
    assert not store.release(old.id, old.lease_token)
    assert published == []  # a lease-lost worker never publishes
    assert store.succeed(new.id, new.lease_token, {"chunks": 3}, lambda: published.append("new"))
    assert published == ["new"]
    done = store.get_job(new.id)
    assert done.status == SUCCEEDED and done.chunks == 3 and done.result_attempt == 2 and done.error is None
    kinds = [e["kind"] for e in store.events(new.id)]
    assert kinds == ["created", "claimed", "lease_expired", "claimed", "succeeded"]


def test_requeue_expired_without_a_claim(store, new_job):
    store.create_job(new_job())
    store.claim(W1, 0.2)
    time.sleep(0.35)
    assert store.requeue_expired() == 1
    assert store.get_job(store.list_jobs("alice")[0].id).status == QUEUED
    assert store.requeue_expired() == 0


def test_max_attempts_by_lease_expiry(store, new_job):
    job = store.create_job(new_job(max_attempts=2))[0]
    for _ in range(2):
        assert store.claim(W1, 0.1).id == job.id
        time.sleep(0.2)
    assert store.claim(W1, 30) is None
    got = store.get_job(job.id)
    assert got.status == FAILED and got.attempts == 2 and "attempt 2 of 2" in got.error and got.finished_at


def test_transient_failure_backs_off_then_fails(store, new_job):
    job = store.create_job(new_job(max_attempts=2))[0]
    c = store.claim(W1, 30)
    assert store.fail(job.id, c.lease_token, "RuntimeError: flaky", retry=True, backoff_s=0.4) == QUEUED
    got = store.get_job(job.id)
    assert got.status == QUEUED and got.error == "RuntimeError: flaky" and got.stage == "retry_wait"
    assert store.claim(W1, 30) is None  # still backing off
    time.sleep(0.5)
    c = store.claim(W1, 30)
    assert c.attempts == 2
    assert store.fail(job.id, c.lease_token, "RuntimeError: flaky again", retry=True, backoff_s=0) == FAILED
    got = store.get_job(job.id)
    assert got.status == FAILED and got.error == "RuntimeError: flaky again"


def test_bad_input_fails_at_once(store, new_job):
    job = store.create_job(new_job())[0]
    c = store.claim(W1, 30)
    assert store.fail(job.id, c.lease_token, "clip.mp4: not a video", retry=False, backoff_s=0) == FAILED
    assert store.get_job(job.id).attempts == 1


def test_cancel_queued_and_running(store, new_job):
    q = store.create_job(new_job())[0]
    r = store.create_job(new_job())[0]
    assert store.cancel(q.id).status == CANCELED
    running = store.claim(W1, 30)
    assert running.id == r.id  # the canceled one is skipped
    assert store.cancel(r.id).status == CANCELED
    assert not store.heartbeat(r.id, running.lease_token, 30)  # the worker learns at its heartbeat
    assert not store.succeed(r.id, running.lease_token, {}, lambda: pytest.fail("published a canceled job"))
    assert store.claim(W1, 30) is None
    assert store.cancel("missing") is None


def test_retry_rules(store, new_job):
    job = store.create_job(new_job())[0]
    with pytest.raises(StateError):
        store.retry(job.id)  # queued
    c = store.claim(W1, 30)
    with pytest.raises(StateError):
        store.retry(job.id)  # running
    store.fail(job.id, c.lease_token, "bad", retry=False, backoff_s=0)
    again = store.retry(job.id)
    assert again.status == QUEUED and again.attempts == 0 and again.error is None
    c = store.claim(W1, 30)
    assert c.attempts == 1
    store.succeed(job.id, c.lease_token, {}, lambda: None)
    with pytest.raises(StateError):
        store.retry(job.id)  # succeeded


def test_release_does_not_use_an_attempt(store, new_job):
    job = store.create_job(new_job())[0]
    c = store.claim(W1, 30)
    assert store.release(job.id, c.lease_token)
    assert store.get_job(job.id).attempts == 0
    assert store.claim(W2, 30).attempts == 1


def test_publish_failure_leaves_job_running(store, new_job):
    job = store.create_job(new_job())[0]
    c = store.claim(W1, 30)

    def broken():
        raise OSError("disk full")

    with pytest.raises(OSError):
        store.succeed(job.id, c.lease_token, {"counters": {"jobs_succeeded": 1}}, broken)
    got = store.get_job(job.id)
    assert got.status == RUNNING and "jobs_succeeded" not in store.counters()
    assert store.succeed(job.id, c.lease_token, {"counters": {"jobs_succeeded": 1}}, lambda: None)
    assert store.counters()["jobs_succeeded"] == 1


def test_idempotency(store, new_job):
    a, created = store.create_job(new_job(idem_key="k1", idem_hash="h1"))
    b, created2 = store.create_job(new_job(idem_key="k1", idem_hash="h1"))
    assert created and not created2 and b.id == a.id
    with pytest.raises(IdempotencyConflict):
        store.create_job(new_job(idem_key="k1", idem_hash="other"))
    c, created3 = store.create_job(new_job(owner="bob", idem_key="k1", idem_hash="other"))
    assert created3 and c.id != a.id  # keys are per owner
    d1 = store.create_job(new_job())[0]
    d2 = store.create_job(new_job())[0]
    assert d1.id != d2.id  # no key: never deduplicated


def test_list_pagination_and_filters(store, new_job):
    ids = [store.create_job(new_job())[0].id for _ in range(5)]
    store.create_job(new_job(owner="bob"))
    page1 = store.list_jobs("alice", limit=2)
    assert [j.id for j in page1] == ids[::-1][:2]
    page2 = store.list_jobs("alice", limit=2, before_seq=page1[-1].seq)
    assert [j.id for j in page2] == ids[::-1][2:4]
    c = store.claim(W1, 30)
    assert [j.id for j in store.list_jobs("alice", status=RUNNING)] == [c.id]
    assert len(store.list_jobs("bob")) == 1
    assert store.counts()[QUEUED] == 5 and store.counts()[RUNNING] == 1


def test_delete_and_counters(store, new_job):
    job = store.create_job(new_job())[0]
    assert store.delete(job.id) and store.get_job(job.id) is None and not store.delete(job.id)
    assert store.events(job.id) == []
    store.add_counter("bytes_uploaded", 10)
    store.add_counter("bytes_uploaded", 5)
    assert store.counters()["bytes_uploaded"] == 15


def test_tokens(store):
    store.add_token("hash1", "alice")
    store.add_token("hash2", "alice")
    assert store.token_owner("hash1") == "alice" and store.token_owner("nope") is None
    assert [t["owner"] for t in store.list_tokens()] == ["alice", "alice"]
    assert store.revoke_tokens("alice") == 2 and store.token_owner("hash1") is None


def test_schema_init_is_idempotent(store_url):
    from traceforge.workers.stores import open_store

    data, url = store_url
    a = open_store(data, url)
    b = open_store(data, url)  # a second process starting up
    a.close()
    b.close()


def test_a_database_from_before_triplets_gets_the_new_columns(tmp_path, new_job):
    """A version-2 database (before the triplet counts) is migrated to the current version, its rows
    kept with counts 0; opening it again changes nothing."""
    import sqlite3

    from traceforge.workers import schema
    from traceforge.workers.stores import open_store

    store = open_store(tmp_path)
    job = store.create_job(new_job())[0]
    store.close()
    conn = sqlite3.connect(tmp_path / "traceforge.db")
    for col in ("triplets", "triplets_3d", "triplets_2d"):
        conn.execute(f"ALTER TABLE jobs DROP COLUMN {col}")
    conn.execute("UPDATE schema_version SET version = 2")
    conn.commit()
    conn.close()
    for _ in range(2):
        store = open_store(tmp_path)
        with store.engine.connect() as c:
            assert schema.current_version(c) == schema.VERSION == 3
        got = store.get_job(job.id)
        assert got.status == "queued" and got.triplets == 0 and got.input_name == "clip.mp4"
        store.close()
    cols = {r[1] for r in sqlite3.connect(tmp_path / "traceforge.db").execute("PRAGMA table_info(jobs)")}
    assert {"triplets", "triplets_3d", "triplets_2d", "chunks", "claims"} <= cols
