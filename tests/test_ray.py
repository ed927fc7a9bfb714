"""`process --engine ray` on a real two-node Ray cluster (a head and one more raylet) with a real S3
server (moto), both in a network namespace with only `lo` up (tests/raycluster.py: started and
stopped by process id; needs root for `ip netns`, skipped otherwise). No client call is mocked.

One batch of 20 small videos and two bad inputs (an empty object, a text file named .mp4), run once
with `--jobs 2` on local disk (the reference), goes from s3:// to s3:// on the cluster: every file the
same, byte for byte, bar the manifests' timings and the inputs' names (a path there, a URL here).
The fault test runs last: it takes the second node down. Without the s3 extra both run on local folders.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="needs the ray extra: pip install 'traceforge[ray]'")

from raycluster import cluster as start_cluster, cmdline, differences, kill, output_folders  # noqa: E402
from traceforge.synthetic.writers import write_video  # noqa: E402

try:
    import moto.server  # noqa: F401
    import s3fs  # noqa: F401

    S3 = True
except ImportError:
    S3 = False
OPTS = ("--chunking", "fixed")
GOOD = [f"s{s}_{i}" for s in range(4) for i in range(5)]  # four scenes, five copies each
BAD = {"empty": "file is empty", "notes": "notes.mp4"}  # input -> what its reason says


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with start_cluster(tmp_path_factory.mktemp("ray"), s3=S3, gpus_per_node=1) as c:  # GPUs: the pool test's
        if c is None:
            pytest.skip("needs root for `ip netns` (Ray must run where only lo is up)")
        yield c


@pytest.fixture(scope="module")
def batch(cluster, scene, tmp_path_factory):
    """The inputs (in the bucket's in/ too), and their --jobs 2 outputs on local disk."""
    d = tmp_path_factory.mktemp("in")
    for s in range(4):
        seq = scene(width=160, height=120, n_frames=8, camera="orbit", object_motion=[(1, 7)], seed=s)
        for i in range(5):
            write_video(d / f"s{s}_{i}.mp4", seq.rgb, seq.fps)
    (d / "empty.mp4").write_bytes(b"")
    (d / "notes.mp4").write_text("this is not a video\n" * 20)
    ref = tmp_path_factory.mktemp("jobs2")
    r = subprocess.run([sys.executable, "-m", "traceforge", "process", str(d), "--out", str(ref), *OPTS, "--jobs", "2"],
                       capture_output=True, text=True, timeout=300, env=cluster.env)
    assert r.returncode == 1 and f"{len(GOOD)} of {len(GOOD) + 2} inputs complete" in r.stdout, r.stdout + r.stderr
    if S3:
        cluster.s3fs(f"fs.mkdir('tfray'); fs.put({str(d)!r} + '/', 'tfray/in/', recursive=True)")
    return d, ref


def _where(batch, tmp_path: Path, name: str) -> tuple[str, str]:
    """(inputs, output) for a run: the bucket's prefixes, or local folders without S3."""
    d, _ = batch
    return ("s3://tfray/in/", f"s3://tfray/{name}/") if S3 else (str(d), str(tmp_path / name))


def _download(cluster, out: str, local: Path) -> Path:
    if not S3:
        return Path(out)
    cluster.s3fs(f"fs.get({out[5:]!r}, {str(local)!r} + '/', recursive=True)")
    return local


def assert_same_as_reference(got: Path, batch, src: str) -> None:
    """The reference's folders, files and bytes (raycluster.differences), the bad inputs failed alone."""
    d, ref = batch
    assert output_folders(ref) == sorted(GOOD + list(BAD))
    assert differences(got, ref, str(d), src) == []
    for vid, why in BAD.items():
        m = json.loads((got / vid / "manifest.json").read_text())
        assert m["status"] == "failed" and why in m["reason"] and "/tmp" not in m["reason"], m


def test_s3_to_s3_on_two_nodes_matches_jobs_2_and_resumes(cluster, batch, tmp_path):
    src, out = _where(batch, tmp_path, "out")
    args = ("process", src, "--out", out, *OPTS, "--engine", "ray", "--address", cluster.address)
    r = cluster.run(*args)
    assert r.returncode == 1, r.stdout + r.stderr  # the two bad inputs, alone
    assert f"{len(GOOD)} of {len(GOOD) + 2} inputs complete, 2 failed" in r.stdout, r.stdout
    got = _download(cluster, out, tmp_path / "got")
    assert_same_as_reference(got, batch, src)
    before = {v: (got / v / "manifest.json").read_bytes() for v in GOOD}
    r2 = cluster.run(*args)  # done ones skipped (their manifests untouched), the bad ones tried again
    assert r2.returncode == 1 and r2.stdout.count("skipped") == len(GOOD), r2.stdout + r2.stderr
    if S3:  # the manifests only
        got = tmp_path / "again"
        cluster.s3fs(f"import os\nfor p in fs.glob({out[5:]!r} + '*/manifest.json'):\n"
                     f"    d = os.path.join({str(got)!r}, p.split('/')[-2]); os.makedirs(d); fs.get_file(p, d + '/manifest.json')")
    assert {v: (got / v / "manifest.json").read_bytes() for v in GOOD} == before
    assert cluster.env["RAY_AUTH_TOKEN"] not in r.stdout + r.stderr + r2.stdout + r2.stderr


# The pool test's driver: `one` loads a CoTracker stand-in through the learned backends' own per-process
# cache, as CoTrackerBackend does, and says which process ran it, whether it loaded the model there, and
# which GPU Ray gave it; each input takes 0.4 s and leaves the process id in a file (argv[3]) when done.
_POOL_DRIVER = r"""
import json, os, sys, time
sys.path.insert(0, sys.argv[2])
import ray, standins
from traceforge.learned import cached_model
from traceforge.ray_engine import run_ray
from traceforge.synthetic.render import SceneSpec, render

seq = render(SceneSpec(width=64, height=48, n_frames=8, camera="orbit", seed=1))
DONE = sys.argv[3]  # a global: `one` goes to the workers by value, where sys.argv is theirs

def one(item, video_id, events):
    loaded = []
    model = cached_model("cotracker", "/stand-in/cotracker.pth", "cpu",
                         lambda: loaded.append(1) or standins.CoTrackerStandIn(seq))
    assert isinstance(model, standins.CoTrackerStandIn)
    time.sleep(0.4)
    with open(DONE, "a") as f:
        f.write(f"{os.getpid()}\n")
    return {"video": video_id, "pid": os.getpid(), "loaded": bool(loaded), "gpus": ray.get_gpu_ids(),
            "node": ray.get_runtime_context().get_node_id()}

ray.init(address=sys.argv[1], log_to_driver=False)
ray.cloudpickle.register_pickle_by_value(standins)  # the workers have no tests/ on their path
print(json.dumps(run_ray([(f"in{i}", f"v{i}") for i in range(8)], one, None, None, num_gpus=1)))
"""


def test_num_gpus_runs_on_an_actor_pool_that_loads_each_model_once_per_worker(cluster, tmp_path):
    """--num-gpus: 8 inputs on a pool of as many actors as the cluster's GPUs hold (2, one a node: Ray's
    GPUs are counted resources, declared here on the CPU); each actor process loads the (stand-in) model
    once, on its first input, and serves the rest with it. One actor is killed once both have done an
    input: its input in hand goes to the other, and every input is done once."""
    import psutil

    done = tmp_path / "done"
    done.touch()
    driver = subprocess.Popen(["ip", "netns", "exec", cluster.ns, sys.executable, "-c", _POOL_DRIVER, cluster.address,
                               str(Path(__file__).parent / "learned"), str(done)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=cluster.env)
    _wait(lambda: len(set(done.read_text().split())) == 2, driver, "both actors did an input")
    victim = int(done.read_text().split()[0])
    kill(psutil.Process(victim))
    out, err = driver.communicate(timeout=300)
    assert driver.returncode == 0, err[-3000:]
    res = json.loads(out.strip().splitlines()[-1])
    assert sorted(x["video"] for x in res) == [f"v{i}" for i in range(8)]  # each once, none lost
    pids = {x["pid"] for x in res}
    assert len(pids) == 2 and victim in pids, res  # the pool: one actor per GPU, each serving several inputs
    assert sum(x["pid"] != victim for x in res) >= 4, res  # the survivor took the victim's share
    for pid in pids:
        assert [x["loaded"] for x in res if x["pid"] == pid].count(True) == 1, res  # loaded once per worker
    assert all(len(x["gpus"]) == 1 for x in res) and len({x["node"] for x in res}) == 2, res  # a GPU each


def test_num_gpus_needs_the_ray_engine():
    r = subprocess.run([sys.executable, "-m", "traceforge", "process", "nothing", "--out", "o", "--num-gpus", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "--num-gpus needs --engine ray" in r.stderr and r.stderr.count("\n") == 1, r.stderr


def _manifests_up(cluster, prefix: str, vid: str = r"[^/ ]+") -> int:
    """Manifests uploaded so far under s3://tfray/PREFIX/ for ids matching ``vid`` (the S3 server's log)."""
    log = (cluster.logs / "moto.log").read_text()
    return len(re.findall(rf'"PUT /tfray/{prefix}/{vid}/manifest\.json HTTP[^"]*" 200', log))


def _wait(cond, driver, what: str, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while not cond():
        assert driver.poll() is None, f"the batch ended before {what}:\n{''.join(driver.communicate())[-3000:]}"
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _busy(cluster) -> list:
    """Ray worker processes running a task now (Ray titles them so)."""
    return [p for p in cluster.processes() if "ray::_task" in cmdline(p)]


def test_faults_mid_batch_lose_no_input(cluster, batch, tmp_path):
    """Runs last (it takes the second node down). First the driver is killed mid-batch (a crash): a
    rerun finishes the rest. During the rerun a Ray worker is killed mid-task, the S3 server is stopped
    and started again on its port (3 s down: connections cut, then refused), and the second node's
    raylet and workers are SIGKILLed: the rerun completes on the head. Every input ends up done once,
    with exactly the reference's files: nothing partial is left or read as done."""
    src, out = _where(batch, tmp_path, "faults")
    args = ("process", src, "--out", out, *OPTS, "--engine", "ray", "--address", cluster.address)
    n = len(GOOD) + len(BAD)
    first = subprocess.Popen(cluster.cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=cluster.env)
    if S3:
        _wait(lambda: _manifests_up(cluster, "faults") >= 6, first, "6 inputs were done")
    else:
        _wait(lambda: len(list(Path(out).glob("[!.]*/manifest.json"))) >= 6, first, "6 inputs were done")
    first.send_signal(signal.SIGKILL)  # `ip netns exec` ran the driver in its own process: this is it
    first.communicate(timeout=30)
    deadline = time.time() + 60
    while _busy(cluster):  # Ray ends the dead driver's tasks: the faults below must hit the rerun's
        assert time.time() < deadline, "the crashed driver's tasks went on running"
        time.sleep(0.1)

    up = _manifests_up(cluster, "faults", "s[^/ ]+") if S3 else 0
    rerun = subprocess.Popen(cluster.cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=cluster.env)
    if S3:  # its workers warm: each upload is then a second or so apart
        _wait(lambda: _manifests_up(cluster, "faults", "s[^/ ]+") > up, rerun, "the rerun published a good input")
    busy = []
    _wait(lambda: busy.extend(_busy(cluster)) or busy, rerun, "a task was seen running")
    kill(busy[0])  # a worker process, mid-task
    if S3:
        cluster.s3_stop()
        time.sleep(3)  # traceforge.fs.retrying waits it out (the client's own retries are off: raycluster)
        assert rerun.poll() is None, "the rerun ended before the S3 server was back"
        cluster.s3_start()
    assert rerun.poll() is None, "the rerun ended before the node was lost"
    cluster.kill_node()
    log, _ = rerun.communicate(timeout=300)
    assert rerun.returncode == 1, log  # the two bad inputs, alone
    assert f"{len(GOOD)} of {n} inputs complete, 2 failed" in log, log
    rows = [ln for ln in log.splitlines() if re.search(r"\b(done|skipped|failed)\b", ln) and ".mp4" in ln]
    assert len(rows) == n, log  # each input once in the summary
    assert 4 <= sum(" skipped " in ln for ln in rows) < n, log  # the crashed run's good ones were not redone
    assert_same_as_reference(_download(cluster, out, tmp_path / "got"), batch, src)
    if S3:  # the outage was felt, and waited out: some task's request failed and was tried again
        errs = "".join(p.read_text(errors="replace") for p in cluster.ray_tmp.glob("session_*/logs/worker-*.err"))
        assert "the store is unreachable for now" in errs
