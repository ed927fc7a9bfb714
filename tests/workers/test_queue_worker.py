"""The worker loop in-process, with the real pipeline on small clips, over both stores."""

from __future__ import annotations

import json
import tarfile
import threading
import time

import pytest

from traceforge.workers.jobs import CANCELED, FAILED, QUEUED, RUNNING, SUCCEEDED, NewJob, WorkerInfo
from traceforge.workers.layout import JobPaths
from traceforge.workers.settings import WorkerSettings
from traceforge.workers.worker import Worker


def _worker(store_url, store, cfg, **kw) -> Worker:
    data, url = store_url
    s = WorkerSettings(data_dir=data, db_url=url, config_path=cfg, lease_s=kw.pop("lease_s", 3.0),
                       heartbeat_s=kw.pop("heartbeat_s", 0.3), cancel_check_s=0.2, poll_s=0.05, backoff_s=0.05,
                       cancel_grace_s=0, **kw)  # in-process: never exit the test process
    return Worker(s, store)


def _submit(store, clip, **kw):
    import uuid

    d = dict(id=uuid.uuid4().hex, owner="alice", input_path=str(clip), input_name=clip.name,
             input_bytes=clip.stat().st_size, video_id=clip.stem, uploaded=False)
    d.update(kw)
    return store.create_job(NewJob(**d))[0]


def test_success_publishes_one_complete_result(store_url, store, fast_cfg, clip_dir):
    data, _ = store_url
    job = _submit(store, clip_dir / "clip.mp4")
    w = _worker(store_url, store, fast_cfg, exit_when_idle=True)
    assert w.run() == 1
    got = store.get_job(job.id)
    assert got.status == SUCCEEDED and got.progress == 1.0 and got.chunks == 2 and got.chunks_3d + got.chunks_2d == 2
    paths = JobPaths(data, job.id)
    assert not paths.attempts.exists(), "attempt folders must be gone after success"
    with tarfile.open(paths.archive) as tar:
        names = tar.getnames()
    assert names[-1] == "clip/manifest.json"
    keys = {n.split("/")[1].split(".")[0] for n in names[:-1]}
    manifest = json.loads((paths.result / "clip" / "manifest.json").read_text())
    assert keys == {t["key"] for t in manifest["triplets"]} and {k[:9] for k in keys} == {"clip-0000", "clip-0001"}
    assert got.triplets == len(keys) > 2 and got.triplets_3d + got.triplets_2d == got.triplets
    info = json.loads((paths.result / "result.json").read_text())
    assert info["attempt"] == 1 and info["archive_bytes"] == paths.archive.stat().st_size
    assert [e["kind"] for e in store.events(job.id)].count("succeeded") == 1
    assert store.counters()["jobs_succeeded"] == 1 and store.counters()["stage_seconds_count:track"] == 1


def test_bad_input_fails_at_once_naming_the_file(store_url, store, fast_cfg, tmp_path):
    bad = tmp_path / "upload" / "broken.mp4"
    bad.parent.mkdir()
    bad.write_bytes(b"\x00\x00\x00\x18ftypisom" + b"\x00" * 500)  # looks like mp4, is not
    job = _submit(store, bad)
    _worker(store_url, store, fast_cfg, exit_when_idle=True).run()
    got = store.get_job(job.id)
    assert got.status == FAILED and got.attempts == 1
    assert got.error.startswith("broken.mp4:") and str(tmp_path) not in got.error


def test_transient_errors_retry_then_fail(store_url, store, fast_cfg, clip_dir, monkeypatch):
    import traceforge.pipeline as pipeline

    calls = []

    def flaky(*a, **k):
        calls.append(1)
        raise RuntimeError("GPU fell off the bus")

    monkeypatch.setattr(pipeline, "process_input", flaky)
    job = _submit(store, clip_dir / "clip.mp4", max_attempts=3)
    w = _worker(store_url, store, fast_cfg)
    for _ in range(60):
        claimed = store.claim(w.info, 3.0)
        if claimed:
            w.run_job(claimed)
        if store.get_job(job.id).status == FAILED:
            break
        time.sleep(0.05)
    got = store.get_job(job.id)
    assert got.status == FAILED and got.attempts == 3 and len(calls) == 3
    assert got.error == "RuntimeError: GPU fell off the bus"
    assert [e["kind"] for e in store.events(job.id)].count("retry_scheduled") == 2


def test_lease_lost_worker_does_not_publish(store_url, store, fast_cfg, clip_dir):
    data, _ = store_url
    job = _submit(store, clip_dir / "clip.mp4")
    stale = store.claim(WorkerInfo("stale", "h", 1), 0.2)
    time.sleep(0.35)  # the stale worker "hung": its lease expired
    fresh = store.claim(WorkerInfo("fresh", "h", 2), 30)
    assert fresh.attempts == 2
    outcome = _worker(store_url, store, fast_cfg).run_job(stale)
    assert outcome == "lost"
    paths = JobPaths(data, job.id)
    assert not paths.result.exists() and not paths.attempt(1).exists()
    got = store.get_job(job.id)
    assert got.status == RUNNING and got.lease_token == fresh.lease_token


def test_cancel_stops_a_running_job_quickly(store_url, store, fast_cfg, clip_dir):
    data, _ = store_url
    job = _submit(store, clip_dir / "long.mp4")
    w = _worker(store_url, store, fast_cfg)
    claimed = store.claim(w.info, 3.0)
    out: list = []
    t = threading.Thread(target=lambda: out.append(w.run_job(claimed)))
    t.start()
    deadline = time.monotonic() + 30
    while store.get_job(job.id).chunks < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    t0 = time.monotonic()
    assert store.cancel(job.id).status == CANCELED
    t.join(15)
    assert not t.is_alive() and time.monotonic() - t0 < 5
    assert out == ["lost"]
    paths = JobPaths(data, job.id)
    assert not paths.result.exists() and not paths.attempt(1).exists()
    assert store.get_job(job.id).status == CANCELED


def test_shutdown_releases_the_job(store_url, store, fast_cfg, clip_dir):
    job = _submit(store, clip_dir / "long.mp4")
    w = _worker(store_url, store, fast_cfg)
    claimed = store.claim(w.info, 3.0)
    w.stop.set()  # SIGTERM arrived
    assert w.run_job(claimed) == "released"
    got = store.get_job(job.id)
    assert got.status == QUEUED and got.attempts == 0


def test_deleted_while_running_leaves_no_files(store_url, store, fast_cfg, clip_dir):
    data, _ = store_url
    job = _submit(store, clip_dir / "long.mp4")
    w = _worker(store_url, store, fast_cfg)
    claimed = store.claim(w.info, 3.0)
    t = threading.Thread(target=w.run_job, args=(claimed,))
    t.start()
    while store.get_job(job.id).chunks < 1:
        time.sleep(0.05)
    store.cancel(job.id)
    store.delete(job.id)
    t.join(15)
    assert not JobPaths(data, job.id).root.exists()


def test_job_config_merges_options(fast_cfg):
    from traceforge.config import load_config
    from traceforge.workers.worker import job_config

    cfg = job_config(load_config(fast_cfg), {"config": {"track": {"fb_max_px": 0.7}}, "tracker": "lk",
                                             "pose": "sensor"})
    assert cfg.chunk.window == 16 and cfg.track.fb_max_px == 0.7 and cfg.tracker == "lk" and cfg.pose == "sensor"


@pytest.mark.parametrize("config,key", [
    ({"instructions": {"base_url": "http://127.0.0.1:9/v1"}}, "options.config.instructions"),
    ({"learned": {"cotracker_weights": "/root/.ssh/id_rsa"}}, "options.config.learned"),
    ({"track": {"grid": 8}}, "options.config.track.grid"),
    ({"chunk": {"window": 1.5}}, "options.config.chunk.window: expected an integer"),
    ({"output": {"previews": 1}}, "options.config.output.previews: expected true or false"),
])
def test_job_config_refuses_operator_settings(fast_cfg, config, key):
    """The worker applies the allow-list itself, whatever the queue holds."""
    from traceforge.config import ConfigError, load_config
    from traceforge.workers.worker import is_permanent, job_config

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as e:
        job_config(load_config(fast_cfg), {"config": config})
    assert is_permanent(e.value)


def test_lease_sees_cancel_between_heartbeats_and_abandons_a_stuck_pipeline(store, new_job):
    from traceforge.workers.lease import Lease

    store.create_job(new_job())
    job = store.claim(WorkerInfo("w", "h", 1), 30)
    stuck = threading.Event()
    with Lease(store, job, 30, heartbeat_s=10, cancel_check_s=0.1, grace_s=0.5, on_stuck=stuck.set) as lease:
        time.sleep(0.3)
        assert not lease.should_cancel()
        t0 = time.monotonic()
        store.cancel(job.id)
        while not lease.should_cancel() and time.monotonic() - t0 < 5:
            time.sleep(0.02)
        assert lease.should_cancel() and time.monotonic() - t0 < 1, "cancel seen long before the 10 s heartbeat"
        assert lease.lost_reason == "job canceled"
        assert stuck.wait(3), "a pipeline that ignores the cancel must be abandoned"


def test_worker_set_overrides_reach_the_base_config_and_child_workers(tmp_path, fast_cfg):
    import argparse

    from traceforge.workers.settings import add_worker_arguments, settings_from_args, worker_argv

    p = argparse.ArgumentParser()
    add_worker_arguments(p, standalone=True)
    args = p.parse_args(["--data", str(tmp_path), "--config", str(fast_cfg), "--set", "chunk.window=8",
                         "--set", "instructions.model=qwen2.5-vl", "--max-jobs", "2"])
    s = settings_from_args(args)
    assert s.max_jobs == 2 and s.config_set == ("chunk.window=8", "instructions.model=qwen2.5-vl")
    again = settings_from_args(p.parse_args(worker_argv(s)))  # what serve hands its local workers
    assert again.config_set == s.config_set
    from traceforge.workers.stores import open_store

    store = open_store(tmp_path)
    try:
        cfg = Worker(again, store=store).base_config()
    finally:
        store.close()
    assert cfg.chunk.window == 8 and cfg.chunk.method == "fixed" and cfg.instructions.model == "qwen2.5-vl"
