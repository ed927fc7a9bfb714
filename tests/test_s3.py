"""`traceforge process s3://... --out s3://...` against a real S3 server: moto in server mode on
127.0.0.1, started by process id and stopped by it (tests/s3server.py; no client call is mocked)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

s3fs = pytest.importorskip("s3fs", reason="needs the s3 extra: pip install 'traceforge[s3]'")
pytest.importorskip("moto.server", reason="needs moto[server] (the test extra)")

from traceforge.synthetic.writers import write_images, write_mcap, write_tum, write_video  # noqa: E402

from s3server import SECRET, free_port as _free_port, moto_env  # noqa: E402

BUCKET = "tfbucket"


@pytest.fixture(scope="module")
def s3_env(tmp_path_factory):
    with moto_env(tmp_path_factory.mktemp("moto")) as env:
        yield env


def _fs(env):
    return s3fs.S3FileSystem(key=env["AWS_ACCESS_KEY_ID"], secret=env["AWS_SECRET_ACCESS_KEY"],
                             client_kwargs={"endpoint_url": env["AWS_ENDPOINT_URL"]}, skip_instance_cache=True)


def traceforge(env, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "traceforge", *args], capture_output=True, text=True, timeout=300,
                          env=env)


@pytest.fixture(scope="module")
def bucket(s3_env, scene, tmp_path_factory):
    """videos/: two good clips (one with a sidecar), a TUM folder, an image folder, an MCAP
    recording with depth, an empty object and a text file."""
    seq = scene(width=160, height=120, n_frames=12, camera="orbit", object_motion=[(2, 10)], seed=7)
    d = tmp_path_factory.mktemp("in")
    write_video(d / "a.mp4", seq.rgb, seq.fps)
    write_video(d / "sub" / "b.mp4", seq.rgb, seq.fps)
    (d / "sub" / "b.json").write_text('{"instruction": "push the box"}')
    write_tum(d / "rec", seq.rgb, seq.depth, seq.K, seq.fps)
    write_images(d / "shots", seq.rgb)
    write_mcap(d / "bag.mcap", seq.rgb, seq.depth, seq.K, seq.fps)
    (d / "empty.mp4").write_bytes(b"")
    (d / "notes.mp4").write_text("this is not a video\n" * 20)
    fs = _fs(s3_env)
    fs.mkdir(BUCKET)
    fs.put(str(d) + "/", f"{BUCKET}/videos/", recursive=True)
    return fs, d


def test_s3_to_s3_batch_isolates_bad_inputs_resumes_and_keeps_no_secret(s3_env, bucket, tmp_path):
    fs, local_in = bucket
    args = ("process", f"s3://{BUCKET}/videos/", "--out", f"s3://{BUCKET}/out/", "--chunking", "fixed")
    r = traceforge(s3_env, *args)
    assert r.returncode == 1, r.stdout + r.stderr  # two bad inputs
    man = {vid: _manifest(fs, vid) for vid in ("a", "b", "rec", "shots", "bag", "empty", "notes")}
    assert all(man[v]["status"] == "done" for v in ("a", "b", "rec", "shots", "bag")), man
    assert man["bag"]["n_3d"] >= 1  # the recording's depth came along from the bucket
    assert man["a"]["source"] == f"s3://{BUCKET}/videos/a.mp4" and man["rec"]["n_3d"] >= 1
    assert "file is empty" in man["empty"]["reason"] and man["empty"]["reason"].startswith(f"s3://{BUCKET}/videos/")
    assert man["notes"]["status"] == "failed" and "/tmp" not in man["notes"]["reason"]
    meta = _json(fs, f"{BUCKET}/out/b/{man['b']['triplets'][0]['key']}.json")
    assert meta["instructions"][0]["text"] == "push the box"  # the sidecar object came along
    for vid in ("a", "b", "rec", "shots", "bag"):  # every file the manifest names is there
        names = {p.rsplit("/", 1)[-1] for p in fs.find(f"{BUCKET}/out/{vid}")}
        for t in man[vid]["triplets"]:
            assert {f"{t['key']}.{f}" for f in ("rgb.jpg", "trace.npy", "valid.npy", "json")} <= names
    # The same input on disk gives the same triplet files, byte for byte.
    local = traceforge(s3_env, "process", str(local_in / "a.mp4"), "--out", str(tmp_path / "out"), "--chunking", "fixed")
    assert local.returncode == 0, local.stderr
    for p in (tmp_path / "out" / "a").iterdir():
        if p.suffix in (".npy", ".npz", ".jpg"):
            assert fs.cat_file(f"{BUCKET}/out/a/{p.name}") == p.read_bytes(), p.name
    # Second run: done inputs skipped (manifests untouched), failed ones retried; a video whose
    # manifest is gone (an upload cut short) is done again.
    stamp = fs.info(f"{BUCKET}/out/a/manifest.json")["LastModified"]
    fs.rm_file(f"{BUCKET}/out/rec/manifest.json")
    r2 = traceforge(s3_env, *args)
    assert r2.returncode == 1 and "skipped" in r2.stdout, r2.stdout + r2.stderr
    fs.invalidate_cache()
    assert fs.info(f"{BUCKET}/out/a/manifest.json")["LastModified"] == stamp
    assert _manifest(fs, "rec")["status"] == "done"
    # Exports and the report read the bucket's done folders.
    tg = traceforge(s3_env, "export", "tracegen", f"s3://{BUCKET}/out/", "-o", str(tmp_path / "tg"), "--include-2d")
    assert tg.returncode == 0, tg.stderr
    assert json.loads(tg.stdout)["samples"] == sum(_manifest(fs, v)["n_triplets"] for v in ("a", "b", "rec", "shots", "bag"))
    rep = traceforge(s3_env, "report", f"s3://{BUCKET}/out/", "-o", str(tmp_path / "r.html"))
    assert rep.returncode == 0 and json.loads((tmp_path / "r.json").read_text())["videos"]["done"] == 5, rep.stderr
    assert (tmp_path / "r.html.data" / "rec" / "manifest.json").exists()  # the page's links have their files
    for out in (r, r2, local, tg, rep):
        assert SECRET not in out.stdout + out.stderr
    for p in fs.find(BUCKET):
        assert SECRET.encode() not in fs.cat_file(p), p


def test_missing_credentials_or_bucket_is_one_line(s3_env, bucket):
    no_creds = {k: v for k, v in s3_env.items() if k not in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")}
    r = traceforge(no_creds, "process", f"s3://{BUCKET}/videos/", "--out", f"s3://{BUCKET}/out2/")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no credentials" in r.stderr, r.stderr
    r = traceforge(s3_env, "process", f"s3://{BUCKET}/videos/", "--out", "s3://no-such-bucket-tf/out/")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no such bucket" in r.stderr, r.stderr
    r = traceforge(s3_env, "process", f"s3://{BUCKET}/nothing-here/", "--out", f"s3://{BUCKET}/out2/")
    assert r.returncode == 2 and "no such object or prefix" in r.stderr, r.stderr


def _json(fs, path: str) -> dict:
    return json.loads(fs.cat_file(path))


def _manifest(fs, vid: str) -> dict:
    return _json(fs, f"{BUCKET}/out/{vid}/manifest.json")


def test_a_store_briefly_down_is_waited_out_and_a_wrong_request_is_not(monkeypatch):
    """traceforge.fs.retrying: a transient failure (the endpoint refusing, a 503) is tried again until
    the time allowed is spent; a failure that says the request is wrong (not found) is raised at once."""
    from botocore.exceptions import EndpointConnectionError

    from traceforge.fs import retrying, transient

    monkeypatch.setattr("traceforge.fs.time.sleep", lambda s: None)
    calls = []

    def flaky(n):
        calls.append(1)
        if len(calls) <= n:
            raise EndpointConnectionError(endpoint_url="http://127.0.0.1:1/b/k")
        return "ok"

    assert retrying("s3://b/k", flaky, 3, seconds=60) == "ok" and len(calls) == 4
    assert transient(OSError(5, "An error occurred (SlowDown): Please reduce your request rate."))
    calls.clear()
    with pytest.raises(FileNotFoundError):
        retrying("s3://b/k", lambda: calls.append(1) or (_ for _ in ()).throw(FileNotFoundError("b/k")), seconds=60)
    assert len(calls) == 1
    calls.clear()
    with pytest.raises(EndpointConnectionError):  # the time allowed spent: the last failure is raised
        retrying("s3://b/k", flaky, 10**6, seconds=0)


def test_an_unreachable_store_fails_the_input_without_raising(monkeypatch, tmp_path):
    """An input whose object cannot be fetched, and whose failed manifest cannot go up either, is a
    failed result (the next run retries it), never an exception out of the worker."""
    from traceforge.batch import run_one
    from traceforge.config import Config
    from traceforge.remote import Item, run_item

    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{_free_port()}")  # nothing listens there
    for k, v in (("AWS_ACCESS_KEY_ID", "k"), ("AWS_SECRET_ACCESS_KEY", SECRET), ("AWS_MAX_ATTEMPTS", "1"),
                 ("TRACEFORGE_STORAGE_RETRY_S", "0"), ("AWS_EC2_METADATA_DISABLED", "true")):
        monkeypatch.setenv(k, v)
    s3fs.S3FileSystem.clear_instance_cache()  # a cached client would keep another endpoint
    try:
        res = run_item(Item(f"s3://{BUCKET}/videos/a.mp4"), "a", f"s3://{BUCKET}/out/", Config(), run=run_one)
    finally:
        s3fs.S3FileSystem.clear_instance_cache()
    assert res.status == "failed" and "cannot reach the storage endpoint" in res.reason, res
    assert "failed manifest was not uploaded" in res.reason and SECRET not in res.reason
