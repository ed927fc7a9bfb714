"""``serve --store s3://...``: inputs and archives in object storage, against a real S3 server (moto in
server mode, tests/s3server.py), a real ``serve`` (uvicorn) and real worker processes; the same job on a
``serve`` without ``--store`` is the reference."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

pytest.importorskip("s3fs", reason="needs the s3 extra: pip install 'traceforge[s3]'")
pytest.importorskip("moto.server", reason="needs moto[server] (the test extra)")

from s3server import SECRET, moto_env, s3fs_for  # noqa: E402
from svc_helpers import REPO, Server, check_archive, free_port, upload, wait_job  # noqa: E402

BUCKET = "tfsvc"
STORE = f"s3://{BUCKET}/pre"
OPTIONS = {"instruction": "push the box"}  # a sidecar travels with the input


@pytest.fixture(scope="module")
def s3_env(tmp_path_factory):
    with moto_env(tmp_path_factory.mktemp("moto")) as env:
        fs = s3fs_for(env)
        fs.mkdir(BUCKET)
        yield env


@pytest.fixture(scope="module")
def servers(s3_env, clips, tmp_path_factory):
    """(with --store, without, the --store one's worker): ``serve --store --workers 0`` and a stand-alone
    worker with a data folder of its own (standing in for another machine: it shares only the database
    and the bucket), beside a ``serve`` without --store (one local worker), all with the S3 variables."""
    root = tmp_path_factory.mktemp("svc_s3")
    with pytest.MonkeyPatch.context() as mp:
        for k in ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION",
                  "AWS_EC2_METADATA_DISABLED", "AWS_SHARED_CREDENTIALS_FILE", "AWS_CONFIG_FILE"):
            mp.setenv(k, s3_env[k])
        store = Server(root / "store", clips["cfg"], workers=0, extra=["--store", STORE])
        log = open(root / "worker.log", "wb")
        worker = subprocess.Popen(
            [sys.executable, "-m", "traceforge.workers", "-v", "--data", str(root / "elsewhere"),
             "--db", f"sqlite:///{store.data / 'traceforge.db'}", "--store", STORE, "--config", str(clips["cfg"]),
             "--lease-s", "3", "--heartbeat-s", "1", "--poll-s", "0.2"],
            cwd=REPO, env=dict(s3_env, PYTHONPATH=str(REPO)), stdout=log, stderr=subprocess.STDOUT)
        try:
            local = Server(root / "local", clips["cfg"], workers=1)
        except BaseException:
            store.stop()
            worker.terminate()
            raise
    yield store, local, (worker, root / "elsewhere", root / "worker.log")
    worker.terminate()
    worker.wait(20)
    log.close()
    store.stop()
    local.stop()


def _members(data: bytes) -> dict[str, bytes]:
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers()}


def _without_timings(manifest: dict) -> dict:
    return {k: v for k, v in manifest.items() if k not in ("timings_s", "wall_s")}


def test_store_keeps_inputs_and_results_in_the_bucket_and_serves_them_as_the_data_folder_does(servers, s3_env,
                                                                                               clips):
    srv, ref, (worker, elsewhere, worker_log) = servers
    fs = s3fs_for(s3_env)
    with srv.client("alice") as c, ref.client("alice") as rc:
        job = upload(c, clips["clip"], OPTIONS).json()
        ref_job = upload(rc, clips["clip"], OPTIONS).json()
        jid = job["id"]
        inputs = sorted(p.rsplit("/", 1)[-1] for p in fs.find(f"{BUCKET}/pre/jobs/{jid}/input"))
        assert inputs == ["clip.json", "clip.mp4"], inputs  # the upload and its sidecar went to the bucket
        assert fs.cat_file(f"{BUCKET}/pre/jobs/{jid}/input/clip.mp4") == clips["clip"].read_bytes()
        assert not (srv.data / "jobs").exists() and not list((srv.data / "incoming").glob("*"))
        job, ref_job = wait_job(c, jid), wait_job(rc, ref_job["id"])
        assert job["status"] == ref_job["status"] == "succeeded", (job, srv.tail())
        assert (job["chunks"], job["triplets"]) == (ref_job["chunks"], ref_job["triplets"])

        # The archive: a whole WebDataset shard, the stored object itself, the same files as without --store.
        r = c.get(f"/v1/jobs/{jid}/archive")
        assert r.status_code == 200 and r.headers["content-type"] == "application/x-tar", r.text
        full = r.content
        manifest = check_archive(full, job["video_id"])
        attempts = {p.split("/attempts/", 1)[1].split("/", 1)[0] for p in fs.find(f"{BUCKET}/pre/jobs/{jid}/attempts")}
        assert len(attempts) == 1, attempts  # only the published attempt is left
        prefix = f"{BUCKET}/pre/jobs/{jid}/attempts/{attempts.pop()}"
        assert fs.cat_file(f"{prefix}/archive.tar") == full
        info = json.loads(fs.cat_file(f"{prefix}/result.json"))
        assert info["archive_bytes"] == len(full) == int(r.headers["content-length"])
        ref_full = rc.get(f"/v1/jobs/{ref_job['id']}/archive").content
        ours, theirs = _members(full), _members(ref_full)
        assert list(ours) == list(theirs)  # same members in the same order
        vid = job["video_id"]
        for name in ours:  # byte for byte, bar the manifest's timings (the tar's mtimes differ)
            if name != f"{vid}/manifest.json":
                assert ours[name] == theirs[name], name
        assert _without_timings(manifest) == _without_timings(json.loads(theirs[f"{vid}/manifest.json"]))
        # Ranges are read from the object: a range, a suffix, a range set, If-None-Match.
        r = c.get(f"/v1/jobs/{jid}/archive", headers={"Range": "bytes=100-5099"})
        assert r.status_code == 206 and r.content == full[100:5100], r.status_code
        assert r.headers["content-range"] == f"bytes 100-5099/{len(full)}"
        r = c.get(f"/v1/jobs/{jid}/archive", headers={"Range": "bytes=-700"})
        assert r.status_code == 206 and r.content == full[-700:]
        r = c.get(f"/v1/jobs/{jid}/archive", headers={"Range": f"bytes=0-9,{len(full) + 5}-"})  # one left
        assert r.status_code == 206 and r.content == full[:10]
        r = c.get(f"/v1/jobs/{jid}/archive", headers={"Range": f"bytes={len(full)}-"})
        assert r.status_code == 416 and r.headers["content-range"] == f"bytes */{len(full)}"
        etag = c.head(f"/v1/jobs/{jid}/archive").headers["etag"]
        assert c.get(f"/v1/jobs/{jid}/archive", headers={"If-None-Match": etag}).status_code == 304
        # Per-file routes and the report read the published attempt.
        key = manifest["triplets"][0]["key"]
        assert c.get(f"/v1/jobs/{jid}/manifest").json()["video_id"] == vid
        r = c.get(f"/v1/jobs/{jid}/chunks/0/rgb.jpg")
        assert r.status_code == 200 and r.content == ours[f"{vid}/{key}.rgb.jpg"]
        r = c.get(f"/v1/jobs/{jid}/triplets/{key}/trace.npy", headers={"Range": "bytes=0-63"})
        assert r.status_code == 206 and r.content == ours[f"{vid}/{key}.trace.npy"][:64]
        missing = c.get(f"/v1/jobs/{jid}/chunks/0/nope.png")
        ref_missing = rc.get(f"/v1/jobs/{ref_job['id']}/chunks/0/nope.png")
        assert missing.status_code == 404 and missing.json() == ref_missing.json()
        responses = [full, c.get(f"/v1/jobs/{jid}").content]
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            pass
        else:
            page = c.get(f"/v1/jobs/{jid}/report")
            assert page.status_code == 200 and f"/v1/jobs/{jid}/triplets/{key}/" in page.text
            responses.append(page.content)
        # Nothing of the job stays on the server's disk.
        assert not (srv.data / "jobs").exists() and not (elsewhere / "jobs").exists()
        assert not [p for p in (elsewhere / "scratch").rglob("*") if p.is_file()] and worker.poll() is None
        # DELETE removes every object of the job; its files are gone for the API too.
        assert c.delete(f"/v1/jobs/{jid}").status_code == 204
        assert fs.find(f"{BUCKET}/pre/jobs/{jid}") == []
        assert c.get(f"/v1/jobs/{jid}/archive").status_code == 404
    # No secret anywhere: the log, the answers, the bucket.
    logs = srv.tail(100000) + worker_log.read_text(errors="replace")
    assert "attempt 1 uploaded" in logs and SECRET not in logs and all(SECRET.encode() not in b for b in responses)
    for p in fs.find(BUCKET):
        assert SECRET.encode() not in fs.cat_file(p), p


def test_a_missing_bucket_or_no_credentials_stop_serve_with_one_line(s3_env, tmp_path):
    def serve(env, store):
        return subprocess.run([sys.executable, "-m", "traceforge.service.cli", "serve", "--data", str(tmp_path / "d"),
                               "--port", str(free_port()), "--workers", "0", "--store", store],
                              capture_output=True, text=True, timeout=60, cwd=REPO, env=env)

    r = serve(s3_env, "s3://no-such-bucket-tf/pre")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "s3://no-such-bucket-tf/pre: no such bucket" in r.stderr and SECRET not in r.stderr + r.stdout
    no_creds = {k: v for k, v in s3_env.items() if k not in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")}
    r = serve(no_creds, STORE)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no credentials" in r.stderr, r.stderr
    r = serve(s3_env, "bucket-without-scheme")
    assert r.returncode == 2 and "not an object-storage URL" in r.stderr, r.stderr


def test_an_attempt_whose_lease_was_lost_is_never_published(s3_env, tmp_path, monkeypatch):
    """The row is the commit point: an attempt uploaded by a worker whose job was canceled under it
    is not published (the row names no attempt, readers see nothing) and its prefix is removed."""
    from traceforge.io.errors import InputError
    from traceforge.workers.jobs import NewJob, WorkerInfo
    from traceforge.workers.layout import ARCHIVE, finish_attempt
    from traceforge.workers.stores import open_store
    from traceforge.workers.storage import open_storage

    for k in ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION"):
        monkeypatch.setenv(k, s3_env[k])
    files = open_storage(tmp_path, f"s3://{BUCKET}/lease")
    files.check()
    src = tmp_path / "clip.mp4"
    src.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(64))
    store = open_store(tmp_path)
    try:
        url = files.save_input("j1", src, "clip.mp4", {"instruction": "x"})
        job = store.create_job(NewJob(id="j1", owner="o", input_path=url, input_name="clip.mp4", input_bytes=76,
                                      video_id="clip"))[0]
        job = store.claim(WorkerInfo("w", "h", 1), 30)
        att = files.attempt(job)
        att.prepare()
        assert (att.input_path.read_bytes()[4:8], (att.input_path.with_suffix(".json")).exists()) == (b"ftyp", True)
        manifest = _fake_attempt(att.work / "clip")
        finish_attempt(att.work, job.id, job.attempts, "clip", manifest)
        extra = att.stage()  # uploaded: every file is in the bucket, but nothing is published yet
        assert extra == {"result_attempt": att.n} and files.fs.exists(f"{att.prefix}/{ARCHIVE}")
        store.cancel(job.id)  # the lease is lost while the worker was uploading
        assert store.succeed(job.id, job.lease_token, {**extra}, att.publish) is False
        att.clean_up("lost", lambda: store.get_job(job.id))
        now = store.get_job(job.id)
        assert now.status == "canceled" and now.result_attempt is None
        assert files.result(now).file(ARCHIVE) is None and files.fs.find(f"{BUCKET}/lease/jobs/j1/attempts") == []
        assert not att.scratch.exists()
        assert files.input_exists(now)
        files.remove_job(job.id)
        assert files.fs.find(f"{BUCKET}/lease/jobs/j1") == [] and not files.input_exists(now)
        store.retry(job.id)  # (the API answers 409 here: input_exists is False) the input is gone: a bad input
        again = files.attempt(store.claim(WorkerInfo("w", "h", 1), 30))
        with pytest.raises(InputError, match="clip.mp4: the uploaded file is gone from storage"):
            again.prepare()
    finally:
        store.close()


def _fake_attempt(folder: Path) -> dict:
    """A complete one-chunk, one-triplet storage-contract folder (what verify_attempt checks)."""
    from traceforge.schema import CHUNK_FILES, TRIPLET_FILES

    folder.mkdir(parents=True)
    key = "clip-0000-000000"
    for f in (*TRIPLET_FILES, *CHUNK_FILES):
        (folder / f"{key}.{f}").write_bytes(f"{key} {f}".encode())
    manifest = {"video_id": "clip", "status": "done", "n_chunks": 1, "n_triplets": 1,
                "chunks": [{"chunk": 0, "frames": [0, 16], "mode": "3d", "triplets": [key]}],
                "triplets": [{"key": key, "chunk": 0, "mode": "3d"}]}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return manifest
