"""`traceforge process` over a directory: bad inputs fail alone, a killed run resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from traceforge.synthetic.writers import write_mcap_strings, write_tum, write_video

from scenetools import video_dir


def traceforge(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "traceforge", *args], capture_output=True, text=True,
                          timeout=300, **kw)


@pytest.fixture(scope="module")
def small(scene):
    return scene(width=160, height=120, n_frames=20, camera="orbit", object_motion=[(4, 16)], seed=7)


def manifest(out: Path, vid: str) -> dict:
    return json.loads((out / vid / "manifest.json").read_text())


def test_bad_inputs_fail_alone_with_clear_reasons(small, tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    seq = small
    write_video(d / "good.mp4", seq.rgb, seq.fps)
    write_tum(d / "good_rgbd", seq.rgb, seq.depth, seq.K, seq.fps)
    (d / "empty.mp4").write_bytes(b"")
    (d / "notes.mp4").write_text("this is not a video\n" * 20)
    data = (d / "good.mp4").read_bytes()
    (d / "truncated.mp4").write_bytes(data[: len(data) // 3])
    write_mcap_strings(d / "chatter.mcap", ["hello", "world"])
    write_video(d / "single.mp4", seq.rgb[:1], seq.fps)
    write_tum(d / "zero_depth", seq.rgb, np.zeros_like(seq.depth), seq.K, seq.fps)
    out = tmp_path / "out"
    r = traceforge("process", str(d), "--out", str(out))
    assert r.returncode == 1, r.stderr
    assert manifest(out, "good")["status"] == "done" and manifest(out, "good_rgbd")["n_3d"] >= 1
    expect = {
        "empty": "empty", "notes": "not a video", "chatter": "no image topic", "single": "too short",
        "zero_depth": "all zeros",
    }
    for vid, words in expect.items():
        m = manifest(out, vid)
        assert m["status"] == "failed", (vid, m)
        assert words in m["reason"].lower() and vid in m["reason"], (vid, m["reason"])
        assert "Traceback" not in m["reason"]
    # a truncated mp4 either decodes what it can or fails with a reason; never a crash
    t = manifest(out, "truncated")
    assert t["status"] == "done" or "truncat" in t["reason"].lower() or "decode" in t["reason"].lower()
    summary = r.stdout + r.stderr
    for vid in list(expect) + ["good", "good_rgbd"]:
        assert vid in summary
    assert "all zeros" in summary


def test_killed_batch_resumes_without_taking_partial_output(small, tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    for i in range(4):
        write_tum(d / f"rec{i}", small.rgb, small.depth, small.K, small.fps)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "traceforge", "process", str(d), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "rec0" / "manifest.json").exists():
        time.sleep(0.02)
    time.sleep(0.3)  # let it get into the next input
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (out / "rec0" / "manifest.json").exists()
    done_before = {p.name for p in out.iterdir() if (p / "manifest.json").exists()}
    assert len(done_before) < 4, "the run finished before it was killed; make the inputs larger"
    # every published folder is complete: no folder without its manifest
    for p in out.iterdir():
        if p.name != ".partial":
            assert (p / "manifest.json").exists(), p
    mtime = (out / "rec0" / "manifest.json").stat().st_mtime_ns
    r = traceforge("process", str(d), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "rec0" / "manifest.json").stat().st_mtime_ns == mtime  # skipped, not redone
    assert "skipped" in r.stdout
    for i in range(4):
        m = manifest(out, f"rec{i}")
        assert m["status"] == "done" and m["n_triplets"] == len(list((out / f"rec{i}").glob("*.trace.npy")))
    assert not (out / ".partial").exists() or not any((out / ".partial").iterdir())
    r = traceforge("process", str(d), "--out", str(out), "--overwrite")
    assert r.returncode == 0 and (out / "rec0" / "manifest.json").stat().st_mtime_ns != mtime


def test_parallel_jobs_and_backends_listing(small, tmp_path):
    d = video_dir(tmp_path / "in", small, 3)
    out = tmp_path / "out"
    r = traceforge("process", str(d), "--out", str(out), "--jobs", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert all(manifest(out, f"v{i}")["status"] == "done" for i in range(3))
    b = traceforge("backends")
    assert b.returncode == 0 and "sensor" in b.stdout and "lk" in b.stdout


def test_default_jobs_fill_the_cpus_within_memory(small, tmp_path, monkeypatch):
    """``--jobs`` 0 (the default): one process a usable CPU, at most one an input and one per 2 GiB
    of available memory; one when a learned backend's weights are set. The outputs are those of
    one process (bar the manifests' timings)."""
    from traceforge import batch
    from traceforge.config import Config
    from traceforge.memory import available_bytes, usable_cpus

    cpus = usable_cpus()
    assert 1 <= cpus <= (os.cpu_count() or 1)
    free = available_bytes()
    assert free is None or free > 0
    n, why = batch.auto_jobs(8, Config())
    assert n == min(cpus, 8, max(1, (free or 1 << 60) // batch.JOB_BYTES)) and "CPU" in why
    assert batch.auto_jobs(1, Config())[0] == 1
    cfg = Config()
    cfg.learned.cotracker_weights = str(tmp_path / "weights.pth")
    assert batch.auto_jobs(8, cfg) == (1, "learned backend weights are set: one process holds the model")
    # A machine with 3 GiB free (a stand-in for the probe: this one has more): one job.
    monkeypatch.setattr(batch, "available_bytes", lambda: 3 << 30)
    n, why = batch.auto_jobs(8, Config())
    assert n == 1 and "3.0 GiB available" in why

    d = video_dir(tmp_path / "in", small, 2)
    outs = {}
    for jobs in ("1", None):
        out = tmp_path / f"out{jobs}"
        r = traceforge("process", str(d), "--out", str(out), *(("--jobs", jobs) if jobs else ()))
        assert r.returncode == 0, r.stdout + r.stderr
        outs[jobs] = out
    for i in range(2):
        a, b = outs["1"] / f"v{i}", outs[None] / f"v{i}"
        files = sorted(p.name for p in a.iterdir() if p.name != "manifest.json")
        assert files == sorted(p.name for p in b.iterdir() if p.name != "manifest.json") and files
        assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files if (a / f).is_file())
    bad = traceforge("process", str(d), "--out", str(tmp_path / "x"), "--jobs", "-1")
    assert bad.returncode != 0 and "--jobs must be 0" in bad.stderr
