"""A real S3 server for the tests: moto in server mode on 127.0.0.1, started by process id and stopped
by it (no client call is mocked), with the environment a client needs to reach it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

SECRET = "tf-test-secret-7f3a9c"  # must never appear in an object, a log, an error or a response


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def moto_env(log_dir: Path) -> Iterator[dict[str, str]]:
    """Start ``python -m moto.server`` on a free loopback port (its log in ``log_dir/moto.log``); yield
    ``os.environ`` plus the AWS variables that point a client at it (key, ``SECRET``, endpoint)."""
    port = free_port()
    log = open(Path(log_dir) / "moto.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=log, stderr=subprocess.STDOUT)
    env = dict(os.environ, AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}", AWS_ACCESS_KEY_ID="tf-test-key",
               AWS_SECRET_ACCESS_KEY=SECRET, AWS_DEFAULT_REGION="us-east-1", AWS_EC2_METADATA_DISABLED="true",
               AWS_SHARED_CREDENTIALS_FILE="/nonexistent", AWS_CONFIG_FILE="/nonexistent")
    try:
        deadline = time.time() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.time() > deadline or proc.poll() is not None:
                    raise RuntimeError("moto server did not start")
                time.sleep(0.1)
        yield env
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
        log.close()


def s3fs_for(env: dict[str, str]):
    """An s3fs file system on the server of ``env`` (its own instance, no listings cache)."""
    import s3fs

    return s3fs.S3FileSystem(key=env["AWS_ACCESS_KEY_ID"], secret=env["AWS_SECRET_ACCESS_KEY"],
                             client_kwargs={"endpoint_url": env["AWS_ENDPOINT_URL"]}, skip_instance_cache=True,
                             use_listings_cache=False)
