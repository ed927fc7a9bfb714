"""`process --engine ray` on a real two-node Ray cluster (a head and one more raylet), started here with
`ray start` and stopped by process id.

Ray binds to the machine's interface address unless that is the only one it has, so the cluster and
the driver run in a network namespace with only `lo` up (needs root for `ip netns`; skipped otherwise).
The nodes authenticate with a token made for the test and passed in the environment only.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="needs the ray extra: pip install 'traceforge[ray]'")

from scenetools import video_dir  # noqa: E402

RAY = str(Path(sys.executable).with_name("ray"))
PORT = 6379  # the namespace is the test's own: nothing else listens there


def _netns_ok(name: str) -> bool:
    try:
        subprocess.run(["ip", "netns", "add", name], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
    return True


def _wait_for(log: Path, proc: subprocess.Popen, what: str, timeout: float = 90) -> None:
    deadline = time.time() + timeout
    while "block forever" not in (log.read_text() if log.exists() else ""):
        if proc.poll() is not None or time.time() > deadline:
            raise RuntimeError(f"{what} did not start:\n{log.read_text()[-2000:]}")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    ns = f"tfray{os.getpid()}"
    if not _netns_ok(ns):
        pytest.skip("needs root for `ip netns` (Ray must run where only lo is up)")
    d = tmp_path_factory.mktemp("ray")
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_USAGE_STATS_ENABLED="0")
    common = ["--num-cpus", "1", "--object-store-memory", str(80 * 2**20), "--disable-usage-stats", "--block"]
    procs = []
    try:
        for what, args in (("head", ["--head", "--port", str(PORT), "--include-dashboard", "false",
                                     "--temp-dir", str(d / "tmp")]),
                           ("node", ["--address", f"127.0.0.1:{PORT}"])):
            log = d / f"{what}.log"
            procs.append(subprocess.Popen(["ip", "netns", "exec", ns, RAY, "start", *args, *common],
                                          stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env))
            _wait_for(log, procs[-1], f"ray {what}")
        yield ns, env
    finally:
        for p in reversed(procs):  # the second node, then the head; each stops its own raylet and workers
            os.kill(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
        left = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
        for pid in left:  # anything of this test's cluster still in its namespace
            try:
                os.kill(int(pid), signal.SIGKILL)
            except ProcessLookupError:
                pass
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _run(ns: str | None, env: dict, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "traceforge", *args]
    return subprocess.run((["ip", "netns", "exec", ns] if ns else []) + cmd, capture_output=True, text=True,
                          timeout=300, env=env)


def test_ray_batch_matches_jobs_2_and_resumes(cluster, scene, tmp_path):
    ns, env = cluster
    seq = scene(width=160, height=120, n_frames=12, camera="orbit", object_motion=[(2, 10)], seed=7)
    d = video_dir(tmp_path / "in", seq, 4)
    (d / "bad.mp4").write_bytes(b"")
    opts = ("--chunking", "fixed")
    r = _run(ns, env, "process", str(d), "--out", str(tmp_path / "ray"), *opts, "--engine", "ray",
             "--address", f"127.0.0.1:{PORT}")
    assert r.returncode == 1, r.stdout + r.stderr  # the one bad input, alone
    assert "4 of 5 inputs complete, 1 failed" in r.stdout and "file is empty" in r.stdout
    jobs = _run(None, env, "process", str(d), "--out", str(tmp_path / "jobs"), *opts, "--jobs", "2")
    assert jobs.returncode == 1, jobs.stderr
    for vid in ("v0", "v1", "v2", "v3", "bad"):
        a = sorted(p.name for p in (tmp_path / "ray" / vid).iterdir())
        assert a == sorted(p.name for p in (tmp_path / "jobs" / vid).iterdir()), vid
        for name in a:
            if name.endswith((".npy", ".npz", ".jpg")):  # JSON and manifests differ in timings only
                assert (tmp_path / "ray" / vid / name).read_bytes() == (tmp_path / "jobs" / vid / name).read_bytes()
    stamp = (tmp_path / "ray" / "v0" / "manifest.json").stat().st_mtime_ns
    r2 = _run(ns, env, "process", str(d), "--out", str(tmp_path / "ray"), *opts, "--engine", "ray",
              "--address", f"127.0.0.1:{PORT}")
    assert r2.returncode == 1 and r2.stdout.count("skipped") == 4, r2.stdout + r2.stderr
    assert (tmp_path / "ray" / "v0" / "manifest.json").stat().st_mtime_ns == stamp
    assert env["RAY_AUTH_TOKEN"] not in r.stdout + r.stderr + r2.stdout + r2.stderr
