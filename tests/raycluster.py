"""A two-raylet Ray cluster and an S3 server (moto) in a private network namespace, started by process id
and stopped by it (never ``ray stop``, which would stop every cluster on the machine): shared by
tests/test_ray*.py and bench/bench_ray.py.

Ray binds to the machine's interface address even when told 127.0.0.1, unless that is the only
address it has, so the cluster, the S3 server and the drivers all run in a network namespace with
only ``lo`` up (``ip netns``: needs root). The nodes authenticate with a token made here and passed in
the environment only.

The S3 server is moto's WSGI app served by a small script (:data:`_MOTO`) that can stop listening and
start again on the same port when told on its stdin: requests in flight and kept-alive connections
are cut, new ones refused, as when a server goes down. The objects are moto's in-memory backends in
that one process, so they outlive the stop, as a real server's stored objects would.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

RAY = str(Path(sys.executable).with_name("ray"))
PORT, S3_PORT = 6379, 5000  # the namespace is the cluster's own: nothing else listens there
TIMINGS = ("timings_s", "wall_s")  # the only manifest fields that differ between two runs of an input

_MOTO = r"""
import socket, sys, threading
from werkzeug.serving import make_server
from moto.moto_server.werkzeug_app import DomainDispatcherApplication, MotoRequestHandler, create_backend_app

app = DomainDispatcherApplication(create_backend_app)  # one app for every start: its objects outlive a stop
conns = set()

class Handler(MotoRequestHandler):
    def setup(self):
        super().setup()
        conns.add(self.connection)

    def finish(self):
        conns.discard(self.connection)
        super().finish()

def serve():
    srv = make_server(sys.argv[1], int(sys.argv[2]), app, threaded=True, request_handler=Handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv

srv = serve()
print("Running on", sys.argv[1], sys.argv[2], flush=True)
for line in sys.stdin:
    if line.strip() == "stop":  # as a crash: no new connection, and the open ones cut
        srv.shutdown()
        srv.server_close()
        for c in list(conns):
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        print("stopped", flush=True)
    elif line.strip() == "start":
        srv = serve()
        print("started", flush=True)
"""


@dataclass
class Cluster:
    ns: str
    env: dict  # for drivers and clients: the cluster's token, the S3 endpoint and its keys
    node_pid: int  # the second node's `ray start --block` (its raylet and workers are its children)
    s3: subprocess.Popen | None = None
    logs: Path = field(default_factory=Path)
    ray_tmp: Path = field(default_factory=Path)  # Ray's own folder: session_*/logs/

    @property
    def address(self) -> str:
        return f"127.0.0.1:{PORT}"

    def run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        """``traceforge ARGS`` in the namespace."""
        return subprocess.run(self.cmd(*args), capture_output=True, text=True, timeout=timeout, env=self.env)

    def cmd(self, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns, sys.executable, "-m", "traceforge", *args]

    def s3fs(self, code: str, timeout: float = 120) -> str:
        """Python with an s3fs client ``fs`` in the namespace (where the S3 server is); its stdout."""
        r = subprocess.run(["ip", "netns", "exec", self.ns, sys.executable, "-c",
                            f"import s3fs; fs = s3fs.S3FileSystem(); {code}"],
                           env=self.env, timeout=timeout, capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"s3fs in the namespace failed:\n{r.stderr[-3000:]}")
        return r.stdout

    def s3_stop(self) -> None:
        self._tell_s3("stop", "stopped")

    def s3_start(self) -> None:
        self._tell_s3("start", "started")

    def _tell_s3(self, what: str, answer: str) -> None:
        # The answers seen so far are counted before the command is sent: counted after it, a fast
        # answer was taken for an old one and waited for again (a CI run timed out on "started").
        log = self.logs / "moto.log"
        before = (log.read_text() if log.exists() else "").count(answer)
        self.s3.stdin.write(what + "\n")
        self.s3.stdin.flush()
        _wait_for(log, self.s3, f"moto {what}", ready=answer, before=before)

    def processes(self) -> list:
        """Every process in the namespace (psutil), those gone meanwhile left out."""
        import psutil

        out = []
        for pid in subprocess.run(["ip", "netns", "pids", self.ns], capture_output=True, text=True).stdout.split():
            try:
                out.append(psutil.Process(int(pid)))
            except psutil.NoSuchProcess:
                pass
        return out

    def kill_node(self) -> None:
        """SIGKILL the second node: its raylet, its workers and its `ray start`."""
        import psutil

        node = psutil.Process(self.node_pid)
        for p in [*node.children(recursive=True), node]:
            kill(p)


def output_folders(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def differences(got: Path, ref: Path, ref_src: str, src: str) -> list[str]:
    """What differs between two batches' outputs: folders, each folder's file names (nothing partial or
    stale beside), each file's bytes; JSON files by value once the reference's input prefix ``ref_src`` is
    read as ``src`` (a local folder as the bucket's URL), manifests bar :data:`TIMINGS`."""
    if output_folders(got) != output_folders(ref):
        return [f"folders: {output_folders(got)} != {output_folders(ref)}"]
    old, new = ref_src.rstrip("/") + "/", src.rstrip("/") + "/"
    diffs = []
    for vid in output_folders(ref):
        names = sorted(p.name for p in (ref / vid).iterdir())
        if sorted(p.name for p in (got / vid).iterdir()) != names:
            diffs.append(f"{vid}: files {sorted(p.name for p in (got / vid).iterdir())} != {names}")
            continue
        for name in names:
            a, b = (got / vid / name).read_bytes(), (ref / vid / name).read_bytes()
            if name.endswith(".json"):
                a, b = json.loads(a), json.loads(b.decode().replace(old, new))
                if name == "manifest.json":
                    for k in TIMINGS:
                        a.pop(k, None), b.pop(k, None)
            if a != b:
                diffs.append(f"{vid}/{name}")
    return diffs


def kill(p) -> None:
    import psutil

    try:
        p.kill()
    except psutil.NoSuchProcess:  # gone already (a worker killed before may have been this node's)
        pass


def cmdline(p) -> str:
    import psutil

    try:
        return " ".join(p.cmdline())
    except psutil.Error:  # gone meanwhile
        return ""


def netns_ok(name: str) -> bool:
    try:
        subprocess.run(["ip", "netns", "add", name], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
    return True


def _wait_for(log: Path, proc: subprocess.Popen, what: str, timeout: float = 90, ready: str = "block forever",
              before: int = 0) -> None:
    """Until ``ready`` is in ``log`` more than ``before`` times."""
    def seen() -> int:
        return (log.read_text() if log.exists() else "").count(ready)

    deadline = time.time() + timeout
    while seen() <= before:
        if proc.poll() is not None or time.time() > deadline:
            raise RuntimeError(f"{what} did not happen:\n{log.read_text()[-2000:]}")
        time.sleep(0.05)


@contextmanager
def cluster(d: Path, s3: bool = True, cpus_per_node: int = 1, gpus_per_node: int = 0):
    """A head and a second node (``cpus_per_node`` CPUs and ``gpus_per_node`` GPUs each: Ray's GPUs are
    counted resources, so a CPU machine can declare some) and, with ``s3``, an S3 server, in a new
    namespace; yields a :class:`Cluster`, or None where ``ip netns`` is refused (not root)."""
    ns = f"tfray{os.getpid()}"
    if not netns_ok(ns):
        yield None
        return
    # A lost node is noticed in about 1.5 s instead of Ray's default of about 15 s.
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_USAGE_STATS_ENABLED="0",
               RAY_health_check_period_ms="500", RAY_health_check_timeout_ms="500",
               RAY_health_check_failure_threshold="3")
    common = ["--num-cpus", str(cpus_per_node), "--num-gpus", str(gpus_per_node), "--object-store-memory", str(80 * 2**20), "--disable-usage-stats",
              "--block"]
    procs = []
    # Ray's session folder holds AF_UNIX sockets, whose paths may not exceed 107 bytes: under a
    # test's tmp_path (pytest-xdist adds popen-gwN/ to it) they did; a short folder of its own.
    ray_tmp = tempfile.mkdtemp(prefix="tfray", dir="/tmp")
    try:
        if s3:  # the nodes' workers inherit the endpoint and keys from their raylet's environment
            env.update(AWS_ENDPOINT_URL=f"http://127.0.0.1:{S3_PORT}", AWS_ACCESS_KEY_ID="tf-ray-key",
                       AWS_SECRET_ACCESS_KEY="tf-ray-secret", AWS_DEFAULT_REGION="us-east-1",
                       AWS_EC2_METADATA_DISABLED="true", AWS_SHARED_CREDENTIALS_FILE="/nonexistent",
                       AWS_CONFIG_FILE="/nonexistent",
                       # One try a request: the client's own retries (botocore's, randomised, up to ~15 s) hide
                       # a short outage or not by chance; without them a fault test sees traceforge's own.
                       AWS_MAX_ATTEMPTS="1")
            log = d / "moto.log"
            procs.append(subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-u", "-c", _MOTO, "127.0.0.1",
                                           str(S3_PORT)], stdin=subprocess.PIPE, stdout=open(log, "w"),
                                          stderr=subprocess.STDOUT, env=env, text=True))
            _wait_for(log, procs[-1], "moto server start", ready="Running on")
        for what, args in (("head", ["--head", "--port", str(PORT), "--include-dashboard", "false",
                                     "--temp-dir", ray_tmp]),
                           ("node", ["--address", f"127.0.0.1:{PORT}"])):
            log = d / f"{what}.log"
            procs.append(subprocess.Popen(["ip", "netns", "exec", ns, RAY, "start", *args, *common],
                                          stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env))
            _wait_for(log, procs[-1], f"ray {what} start")
        yield Cluster(ns, env, procs[-1].pid, procs[0] if s3 else None, d, Path(ray_tmp))
    finally:
        for p in reversed(procs):  # the second node, then the head; each stops its own raylet and workers
            if p.poll() is not None:  # the fault test killed it
                continue
            os.kill(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
        for p in Cluster(ns, env, 0).processes():  # anything of this cluster still in its namespace
            kill(p)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        shutil.rmtree(ray_tmp, ignore_errors=True)
