"""`process --engine ray` on a real two-node Ray cluster (a head and one more raylet), started here with
`ray start` and stopped by process id.

Ray binds to the machine's interface address unless that is the only one it has, so the cluster and
the driver run in a network namespace with only `lo` up (needs root for `ip netns`; skipped otherwise).
The nodes authenticate with a token made for the test and passed in the environment only.
"""

from __future__ import annotations

import json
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
PORT, S3_PORT = 6379, 5000  # the namespace is the test's own: nothing else listens there
try:
    import moto.server  # noqa: F401
    import s3fs  # noqa: F401

    S3 = True
except ImportError:
    S3 = False


def _netns_ok(name: str) -> bool:
    try:
        subprocess.run(["ip", "netns", "add", name], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
    return True


def _wait_for(log: Path, proc: subprocess.Popen, what: str, timeout: float = 90, ready: str = "block forever") -> None:
    deadline = time.time() + timeout
    while ready not in (log.read_text() if log.exists() else ""):
        if proc.poll() is not None or time.time() > deadline:
            raise RuntimeError(f"{what} did not start:\n{log.read_text()[-2000:]}")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    ns = f"tfray{os.getpid()}"
    if not _netns_ok(ns):
        pytest.skip("needs root for `ip netns` (Ray must run where only lo is up)")
    d = tmp_path_factory.mktemp("ray")
    # A lost node is noticed in about 1.5 s instead of Ray's default of about 15 s.
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_USAGE_STATS_ENABLED="0",
               RAY_health_check_period_ms="500", RAY_health_check_timeout_ms="500",
               RAY_health_check_failure_threshold="3")
    common = ["--num-cpus", "1", "--object-store-memory", str(80 * 2**20), "--disable-usage-stats", "--block"]
    procs = []
    try:
        if S3:  # an S3 server beside the cluster, in its namespace; the nodes' workers get its address
            env.update(AWS_ENDPOINT_URL=f"http://127.0.0.1:{S3_PORT}", AWS_ACCESS_KEY_ID="tf-ray-key",
                       AWS_SECRET_ACCESS_KEY="tf-ray-secret", AWS_DEFAULT_REGION="us-east-1",
                       AWS_EC2_METADATA_DISABLED="true", AWS_SHARED_CREDENTIALS_FILE="/nonexistent",
                       AWS_CONFIG_FILE="/nonexistent")
            log = d / "moto.log"
            procs.append(subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "moto.server", "-H",
                                           "127.0.0.1", "-p", str(S3_PORT)], stdout=open(log, "wb"),
                                          stderr=subprocess.STDOUT, env=env))
            _wait_for(log, procs[-1], "moto server", ready="Running on")
        for what, args in (("head", ["--head", "--port", str(PORT), "--include-dashboard", "false",
                                     "--temp-dir", str(d / "tmp")]),
                           ("node", ["--address", f"127.0.0.1:{PORT}"])):
            log = d / f"{what}.log"
            procs.append(subprocess.Popen(["ip", "netns", "exec", ns, RAY, "start", *args, *common],
                                          stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env))
            _wait_for(log, procs[-1], f"ray {what}")
        yield ns, env, procs[-1].pid
    finally:
        for p in reversed(procs):  # the second node, then the head; each stops its own raylet and workers
            if p.poll() is not None:  # the fault test killed it
                continue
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
    """s3:// to s3:// (local folders without the s3 extra) on the two nodes: the same files as --jobs 2."""
    ns, env, _ = cluster
    seq = scene(width=160, height=120, n_frames=12, camera="orbit", object_motion=[(2, 10)], seed=7)
    d = video_dir(tmp_path / "in", seq, 3)
    (d / "bad.mp4").write_bytes(b"")
    opts = ("--chunking", "fixed")
    jobs = _run(None, env, "process", str(d), "--out", str(tmp_path / "jobs"), *opts, "--jobs", "2")
    assert jobs.returncode == 1, jobs.stderr
    got = tmp_path / "ray"
    if S3:
        _in_ns(ns, env, f"fs.mkdir('tfray'); fs.put({str(d)!r} + '/', 'tfray/in/', recursive=True)")
    src, out = ("s3://tfray/in/", "s3://tfray/out/") if S3 else (str(d), str(got))
    ray_args = ("process", src, "--out", out, *opts, "--engine", "ray", "--address", f"127.0.0.1:{PORT}")
    r = _run(ns, env, *ray_args)
    assert r.returncode == 1, r.stdout + r.stderr  # the one bad input, alone
    assert "3 of 4 inputs complete, 1 failed" in r.stdout and "file is empty" in r.stdout
    if S3:
        _in_ns(ns, env, f"fs.get('tfray/out/', {str(got)!r} + '/', recursive=True)")
    for vid in ("v0", "v1", "v2", "bad"):
        names = sorted(p.name for p in (got / vid).iterdir())
        assert names == sorted(p.name for p in (tmp_path / "jobs" / vid).iterdir()), vid
        for name in names:
            if name.endswith((".npy", ".npz", ".jpg")):  # JSON and manifests differ in timings only
                assert (got / vid / name).read_bytes() == (tmp_path / "jobs" / vid / name).read_bytes(), name
    before = (got / "v0" / "manifest.json").read_bytes()
    r2 = _run(ns, env, *ray_args)
    assert r2.returncode == 1 and r2.stdout.count("skipped") == 3, r2.stdout + r2.stderr
    if S3:
        _in_ns(ns, env, f"fs.get_file('tfray/out/v0/manifest.json', {str(got / 'v0' / 'manifest.json')!r})")
    assert (got / "v0" / "manifest.json").read_bytes() == before  # not redone (its timings would differ)
    assert env["RAY_AUTH_TOKEN"] not in r.stdout + r.stderr + r2.stdout + r2.stderr


def _in_ns(ns: str, env: dict, code: str) -> None:
    """Python with an s3fs client ``fs`` in the namespace (where the S3 server is)."""
    subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", f"import s3fs; fs = s3fs.S3FileSystem(); {code}"],
                   check=True, env=env, timeout=60)


def _ns_processes(ns: str) -> list:
    import psutil

    out = []
    for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
        try:
            out.append(psutil.Process(int(pid)))
        except psutil.NoSuchProcess:
            pass
    return out


def _cmdline(p) -> str:
    import psutil

    try:
        return " ".join(p.cmdline())
    except psutil.Error:  # gone meanwhile
        return ""


def _kill(p) -> None:
    import psutil

    try:
        p.kill()
    except psutil.NoSuchProcess:  # already gone (the worker killed first may have been this node's)
        pass


def test_a_killed_worker_and_a_lost_node_lose_no_input(cluster, scene, tmp_path):
    """Runs last: it takes the second node down. A Ray worker is killed mid-task, then the second node
    (its raylet and workers, SIGKILL): the batch finishes on the head, every input done exactly once."""
    import psutil

    ns, env, node_pid = cluster
    seq = scene(width=160, height=120, n_frames=24, camera="orbit", object_motion=[(4, 18)], seed=3)
    d = video_dir(tmp_path / "in", seq, 4)
    out = tmp_path / "out"
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "traceforge", "process", str(d), "--out", str(out),
           "--chunking", "fixed", "--engine", "ray", "--address", f"127.0.0.1:{PORT}"]
    driver = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    deadline = time.time() + 120
    victim = None
    while victim is None and time.time() < deadline and driver.poll() is None:
        busy = [p for p in _ns_processes(ns) if "ray::_task" in _cmdline(p)]
        victim = busy[0] if busy else None
        time.sleep(0.1)
    assert victim is not None, "no task was seen running"
    _kill(victim)  # a worker process, mid-task
    node = psutil.Process(node_pid)
    for p in [*node.children(recursive=True), node]:  # the second node: its raylet and its workers
        _kill(p)
    log, _ = driver.communicate(timeout=300)
    assert driver.returncode == 0, log
    assert "4 of 4 inputs complete" in log
    for i in range(4):
        m = json.loads((out / f"v{i}" / "manifest.json").read_text())
        assert m["status"] == "done" and m["n_triplets"] == len(list((out / f"v{i}").glob("*.trace.npy")))
    assert sorted(p.name for p in out.iterdir() if p.name != ".partial") == [f"v{i}" for i in range(4)]
