"""Workers SIGKILLed mid-job (6 kills over 12 jobs): ``serve`` restarts them, leases expire, every job
still ends ``succeeded`` exactly once with one complete archive, and no attempt folder survives."""

from __future__ import annotations

import os
import re
import signal
import time

import httpx
import pytest
from svc_helpers import Server, check_archive, upload

N_JOBS, N_KILLS = 12, 6  # 20 and 10 took 66-73 s of a CI run that must stay under 20 minutes


def _ppid(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


@pytest.fixture
def crash_server(tmp_path, clips):
    srv = Server(tmp_path / "data", clips["cfg_one"], workers=2, lease_s=3.0, heartbeat_s=1.0)
    yield srv
    srv.stop()


def test_sigkill_workers_every_job_succeeds_once(crash_server, clips):
    srv = crash_server
    with srv.client("alice") as c:
        ids = []
        for _ in range(N_JOBS):
            r = upload(c, clips["medium"])
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        killed_jobs: set[str] = set()
        killed_pids: set[int] = set()
        # A liveness bound, not a speed one: 18 runs of a 4-5 s job on 2 workers, beside the other test
        # process; on a day this machine ran 1.6x slower they took over 150 s.
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            jobs = {j["id"]: j for j in c.get("/v1/jobs", params={"page_size": 200}).json()["jobs"]}
            if all(jobs[i]["status"] in ("succeeded", "failed", "canceled") for i in ids):
                break
            if len(killed_jobs) < N_KILLS:
                for j in jobs.values():
                    w = j["worker"]
                    if (j["status"] == "running" and j["attempts"] == 1 and j["id"] not in killed_jobs and w
                            and w["pid"] not in killed_pids and _ppid(w["pid"]) == srv.proc.pid):
                        os.kill(w["pid"], signal.SIGKILL)  # only ever a child of our serve
                        killed_jobs.add(j["id"])
                        killed_pids.add(w["pid"])
                        break
            time.sleep(0.15)
        final = {i: c.get(f"/v1/jobs/{i}").json() for i in ids}
        assert len(killed_jobs) == N_KILLS, f"only {len(killed_jobs)} kills landed"
        bad = {i: (j["status"], j["error"]) for i, j in final.items() if j["status"] != "succeeded"}
        assert not bad, f"jobs did not succeed: {bad}\n{srv.tail()}"

        for i in ids:
            job = final[i]
            kinds = [e["kind"] for e in c.get(f"/v1/jobs/{i}/events").json()["events"]]
            assert kinds.count("succeeded") == 1, kinds
            if i in killed_jobs:
                assert job["attempts"] == 2 and "lease_expired" in kinds, (job, kinds)
            ar = c.get(f"/v1/jobs/{i}/archive")
            assert ar.status_code == 200
            manifest = check_archive(ar.content, job["video_id"])
            root = srv.data / "jobs" / i
            assert sorted(p.name for p in root.iterdir()) == ["input", "result"], "attempt folders left behind"
            result = root / "result"
            assert sorted(p.name for p in result.iterdir()) == sorted([job["video_id"], "archive.tar", "result.json"])
            files = sorted(p.name for p in (result / job["video_id"]).iterdir())
            expect = sorted(["manifest.json"] + [n.split("/", 1)[1] for n in _names(ar.content)[:-1]])
            assert files == expect, "published folder and archive disagree"
            assert manifest["n_chunks"] == 4 == job["chunks"]
            assert (result / "archive.tar").read_bytes() == ar.content

        metrics = httpx.get(srv.url + "/metrics").text
        assert re.search(rf"^traceforge_jobs_succeeded_total {N_JOBS}$", metrics, re.M), "each success counted once"
        assert httpx.get(srv.url + "/healthz").status_code == 200
        log = srv.tail(100000)
        assert log.count("exited with signal SIGKILL") == N_KILLS, "serve must notice and restart every killed worker"
        assert not list((srv.data / "incoming").glob("*"))


def _names(tar_bytes: bytes) -> list[str]:
    import tarfile
    from io import BytesIO

    with tarfile.open(fileobj=BytesIO(tar_bytes)) as t:
        return t.getnames()
