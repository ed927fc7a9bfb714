"""The command line: ``submit`` (local paths into the queue), stand-alone ``worker``s, and the
multi-machine set-up (API and workers as separate processes sharing PostgreSQL and a data folder)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from svc_helpers import REPO, Server, check_archive, pg_reason, pg_schema_url, upload, wait_job

ENV = dict(os.environ, PYTHONPATH=str(REPO), GLOG_minloglevel="2")


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "traceforge.service.cli", *args], cwd=REPO, env=ENV, capture_output=True,
                          text=True, timeout=timeout)


def _worker(data, cfg, *extra: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "traceforge.service.cli", "worker", "--data", str(data), "--config", str(cfg),
                             "--poll-s", "0.2", "--heartbeat-s", "1", "--lease-s", "5", *extra], cwd=REPO,
                            env=env or ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        p.wait(20)


def test_submit_follows_the_batch(tmp_path, clips):
    inputs = tmp_path / "inputs"
    (inputs / "sub").mkdir(parents=True)
    shutil.copy(clips["clip"], inputs / "clip.mp4")
    shutil.copy(clips["clip"], inputs / "sub" / "clip.mp4")
    (inputs / "notes.txt").write_text("not an input")
    data = tmp_path / "data"
    w = _worker(data, clips["cfg"])
    try:
        r = _cli("submit", str(inputs), "--data", str(data), "--tracker", "lk")
    finally:
        _stop(w)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 of 2 jobs succeeded" in r.stdout and "queued 2 job(s)" in r.stderr
    from traceforge.workers.stores import open_store

    store = open_store(data)
    jobs = store.list_jobs("local")
    assert sorted(j.video_id for j in jobs) == ["clip", "clip_2"]  # the same ids `traceforge process` gives
    for j in jobs:
        assert j.status == "succeeded" and j.options == {"tracker": "lk"} and not j.uploaded
        assert (data / "jobs" / j.id / "result" / j.video_id / "manifest.json").is_file()
    store.close()


def test_submit_no_wait_then_worker_until_idle(tmp_path, clips):
    data = tmp_path / "data"
    r = _cli("submit", str(clips["clip"]), str(tmp_path / "missing.mp4"), "--data", str(data), "--no-wait")
    assert r.returncode == 0, r.stderr
    ids = [line.split("\t")[0] for line in r.stdout.splitlines()]
    assert len(ids) == 2
    w = subprocess.run([sys.executable, "-m", "traceforge.service.cli", "worker", "--data", str(data), "--config",
                        str(clips["cfg"]), "--exit-when-idle"], cwd=REPO, env=ENV, capture_output=True, timeout=120)
    assert w.returncode == 0
    from traceforge.workers.stores import open_store

    store = open_store(data)
    by_name = {j.input_name: j for j in store.list_jobs("local")}
    assert by_name["clip.mp4"].status == "succeeded"
    assert by_name["missing.mp4"].status == "failed" and "no such file" in by_name["missing.mp4"].error
    store.close()


def test_postgres_api_and_remote_workers(tmp_path, clips):
    """``serve --workers 0`` plus two stand-alone workers (standing in for other machines), all on one
    PostgreSQL schema and one shared data folder."""
    why = pg_reason()
    if why:
        pytest.skip(why)
    url = pg_schema_url()
    data = tmp_path / "shared"
    srv = Server(data, clips["cfg"], workers=0, extra=["--db", url])
    env = dict(ENV, TRACEFORGE_DB=url)  # the URL may also come from the environment
    workers = [_worker(data, clips["cfg"], env=env) for _ in range(2)]
    try:
        with srv.client("alice") as c:
            ids = [upload(c, clips["clip"]).json()["id"] for _ in range(6)]
            final = [wait_job(c, i, timeout=120) for i in ids]
            assert all(j["status"] == "succeeded" for j in final), final
            for j in final[:2]:
                check_archive(c.get(f"/v1/jobs/{j['id']}/archive").content, j["video_id"])
            holders = set()
            for i in ids:
                claimed = [e["detail"] for e in c.get(f"/v1/jobs/{i}/events").json()["events"] if e["kind"] == "claimed"]
                holders.add(claimed[-1].split()[0])
            assert len(holders) == 2, "both workers should have taken jobs"
            assert "traceforge_jobs_succeeded_total 6" in httpx.get(srv.url + "/metrics").text
        assert not (data / "traceforge.db").exists(), "with --db nothing goes to SQLite"
    finally:
        for w in workers:
            _stop(w)
        srv.stop()
        from traceforge.workers.stores import open_store

        open_store(data, url, init=False).drop_schema()  # type: ignore[attr-defined]


def test_api_process_stays_light():
    """The API side (app, CLI, options validation) never loads the pipeline's heavy modules."""
    code = ("import sys, tempfile; from traceforge.service.app import create_app; from traceforge.service.settings import ServiceSettings; "
            "import traceforge.service.cli; from traceforge.service.options import parse_options; "
            "create_app(ServiceSettings.from_env(tempfile.mkdtemp())); parse_options(b'{\"config\": {}}'); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'pycolmap', 'cv2', 'av', 'numpy'}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=ENV, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_sigterm_gives_the_job_back(tmp_path, clips):
    """A stand-alone worker stopped mid-job (SIGTERM) releases it: queued again, no attempt used."""
    import time

    from traceforge.workers.stores import open_store

    data = tmp_path / "data"
    r = _cli("submit", str(clips["long"]), "--data", str(data), "--no-wait")
    job_id = r.stdout.split("\t")[0]
    store = open_store(data)
    w = _worker(data, clips["cfg"])
    try:
        deadline = time.monotonic() + 60
        while store.get_job(job_id).chunks < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        w.send_signal(signal.SIGTERM)
        assert w.wait(20) == 0, w.stderr.read().decode()[-2000:]
    finally:
        _stop(w)
    job = store.get_job(job_id)
    assert job.status == "queued" and job.attempts == 0, job
    assert [e["kind"] for e in store.events(job_id)][-1] == "released"
    store.close()


def test_serve_starts_a_worker_a_cpu_by_default(tmp_path, clips):
    """``serve`` without ``--workers``: as many local workers as ``process --jobs 0`` would run
    processes (:func:`traceforge.batch.auto_jobs`: one a usable CPU within the available memory),
    each a ``traceforge.workers`` child of the server; ``--workers -1`` is refused in one line."""
    from traceforge.batch import auto_jobs
    from traceforge.config import Config
    from traceforge.memory import usable_cpus

    want, why = auto_jobs(usable_cpus(), Config())
    with Server(tmp_path / "data", clips["cfg"], workers=None) as srv:
        deadline, kids = time.monotonic() + 30, []
        while time.monotonic() < deadline:
            kids = []
            for d in Path("/proc").iterdir():
                try:
                    argv = (d / "cmdline").read_bytes().split(b"\0")
                except (OSError, ValueError):
                    continue
                if b"traceforge.workers" in argv and str(srv.proc.pid).encode() in argv:
                    kids.append(d.name)
            if len(kids) >= want:
                break
            time.sleep(0.2)
        assert len(kids) == want, (kids, srv.tail())
        assert f"{want} local worker{'s' if want != 1 else ''} ({why})" in srv.tail()
    r = _cli("serve", "--data", str(tmp_path / "d2"), "--workers", "-1")
    assert r.returncode == 2 and "expected auto or a number of worker processes (0: none), got '-1'" in r.stderr
