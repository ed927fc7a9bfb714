"""Storage faults during an upload (issue 32, row 7), against a real ``serve``: a full disk and a
read-only ``incoming/`` or ``jobs/`` are 507 (the server's fault, logged for the operator), never a
422 that blames the client or a 500, and nothing is left behind.

The faults are real: a small or read-only tmpfs mounted over the folder (needs root; skipped
otherwise)."""

from __future__ import annotations

import os
import subprocess

import pytest
from svc_helpers import Server, upload


def _mount(path, *options: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(("size=1m", *options)), "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.strip()}")


def _umount(path) -> None:
    subprocess.run(["umount", str(path)], check=True)


@pytest.fixture(scope="module")
def storage_server(tmp_path_factory, clips):
    if os.geteuid() != 0:
        pytest.skip("mounting a small or read-only tmpfs needs root")
    srv = Server(tmp_path_factory.mktemp("storage") / "data", clips["cfg"], workers=0)
    yield srv
    srv.stop()


def _no_jobs(c) -> bool:
    return c.get("/v1/jobs").json()["jobs"] == []


@pytest.mark.parametrize("folder,options", [("incoming", ()), ("incoming", ("ro",)), ("jobs", ("ro",))],
                         ids=["incoming-full", "incoming-read-only", "jobs-read-only"])
def test_storage_fault_is_507_and_leaves_nothing(storage_server, clips, folder, options):
    big = b"\x00\x00\x00\x18ftypisom" + os.urandom(2 << 20)  # twice the 1 MiB tmpfs
    path = storage_server.data / folder
    _mount(path, *options)
    try:
        with storage_server.client("alice") as c:
            r = upload(c, clips["clip"]) if folder == "jobs" or options else \
                c.post("/v1/jobs", files={"file": ("big.mp4", big)})
            assert r.status_code == 507, r.text
            detail = r.json()["detail"]
            assert detail.startswith("the server cannot store the upload right now (") and "operator" in detail
            assert str(storage_server.data) not in detail  # no server path for the client
            assert _no_jobs(c)
            assert c.get("/healthz").status_code == 200
        assert not any(path.iterdir()), f"{folder}/ keeps {list(path.iterdir())}"
    finally:
        _umount(path)
    assert not list((storage_server.data / "incoming").glob(".*.part"))
    assert "cannot store an upload under" in storage_server.tail(200)  # the operator's line, with the path
    with storage_server.client("alice") as c:  # storage back: uploads work again
        r = upload(c, clips["clip"])
        assert r.status_code == 202, r.text
        assert c.delete(f"/v1/jobs/{r.json()['id']}").status_code == 204
