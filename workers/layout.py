"""Where a job's files live under the data folder, and how a finished attempt is published.

::

    DATA/traceforge.db                      SQLite job store (unless --db names PostgreSQL)
    DATA/incoming/                          uploads being received (moved into the job when complete)
    DATA/jobs/<id>/input/<name>             the uploaded file, and its sidecar <stem>.json
    DATA/jobs/<id>/attempts/<n>/            attempt n's work: <video_id>/ (storage contract), archive.tar
    DATA/jobs/<id>/result/                  the published attempt: <video_id>/, archive.tar, result.json

An attempt writes only inside its own folder. Publishing is one ``rename`` of the whole folder to
``result/``, done while the store holds the job's row and has confirmed the worker's lease, so
readers see either no result or a complete one, and a worker that lost its lease never publishes.
The archive is built once, inside the attempt folder, before the rename: it never changes after
publication, so HTTP Range requests against it are always consistent.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tarfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ARCHIVE = "archive.tar"
RESULT_INFO = "result.json"
# traceforge.schema is the contract's light module (no numpy/cv2), so the API may import it
from traceforge.schema import CHUNK_FILES, MANIFEST, TRIPLET_FILES, read_manifest


@dataclass(frozen=True)
class JobPaths:
    """The folders of one job."""

    data: Path
    job_id: str

    @property
    def root(self) -> Path:
        return self.data / "jobs" / self.job_id

    @property
    def input_dir(self) -> Path:
        return self.root / "input"

    @property
    def attempts(self) -> Path:
        return self.root / "attempts"

    def attempt(self, n: int) -> Path:
        return self.attempts / str(n)

    @property
    def result(self) -> Path:
        return self.root / "result"

    @property
    def archive(self) -> Path:
        return self.result / ARCHIVE

    def video_dir(self, video_id: str) -> Path:
        return self.result / video_id


def incoming_dir(data: Path) -> Path:
    return Path(data) / "incoming"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def build_archive(attempt_dir: Path, video_id: str) -> tuple[int, str]:
    """Write ``attempt_dir/archive.tar`` from ``attempt_dir/video_id``; returns (bytes, sha256).

    Members are ``<video_id>/<key>.<field>.<ext>`` sorted by name, so each triplet's files (with its
    chunk's extras on the first triplet) are contiguous (one WebDataset sample), then
    ``<video_id>/manifest.json`` last. Only regular files,
    with fixed owner and mode, so the archive depends on the content alone (plus mtimes).
    """
    folder = attempt_dir / video_id
    # Every regular file the writer produced (nested ones too, should the contract grow some).
    names = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and not p.is_symlink())
    names.remove(MANIFEST)
    names.append(MANIFEST)
    tmp = attempt_dir / f".{ARCHIVE}.{uuid.uuid4().hex[:8]}.tmp"
    with open(tmp, "wb") as raw:
        with tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as tar:
            for name in names:
                path = folder / name
                st = path.stat()
                info = tarfile.TarInfo(f"{video_id}/{name}")
                info.size, info.mtime, info.mode = st.st_size, int(st.st_mtime), 0o644
                info.uid = info.gid = 0
                info.uname = info.gname = ""
                with open(path, "rb") as f:
                    tar.addfile(info, f)
        raw.flush()
        os.fsync(raw.fileno())
    os.replace(tmp, attempt_dir / ARCHIVE)
    h = hashlib.sha256()
    with open(attempt_dir / ARCHIVE, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return (attempt_dir / ARCHIVE).stat().st_size, h.hexdigest()


def finish_attempt(attempt_dir: Path, job_id: str, attempt: int, video_id: str, manifest: dict[str, Any]) -> dict:
    """Make an attempt folder publishable: drop the writer's staging folder, build the archive,
    write ``result.json`` (which attempt produced the result, archive size and digest)."""
    shutil.rmtree(attempt_dir / ".partial", ignore_errors=True)
    size, digest = build_archive(attempt_dir, video_id)
    info = {"job_id": job_id, "attempt": attempt, "video_id": video_id, "archive_bytes": size,
            "archive_sha256": digest, "n_chunks": manifest.get("n_chunks", 0),
            "n_triplets": manifest.get("n_triplets", 0), "keys": [t["key"] for t in manifest.get("triplets", [])]}
    tmp = attempt_dir / f".{RESULT_INFO}.tmp"
    tmp.write_text(json.dumps(info, indent=2) + "\n")
    os.replace(tmp, attempt_dir / RESULT_INFO)
    return info


class TornAttempt(RuntimeError):
    """An attempt folder disagrees with its own manifest or archive; it is never published."""



def verify_attempt(attempt_dir: Path, video_id: str) -> None:
    """Check, just before publishing, that ``attempt_dir`` is whole: every triplet key of every chunk
    in its manifest has its files (and each chunk's first triplet the chunk's raw arrays), and ``archive.tar`` (as ``result.json`` describes it) holds exactly the folder's files at
    their sizes. Raises :class:`TornAttempt` naming what is missing (e.g. files removed under a worker).

    Reads tar headers and directory entries only, so it is cheap enough to run while the store holds
    the job's row.
    """
    folder = attempt_dir / video_id
    manifest = read_manifest(folder)
    if manifest is None:
        raise TornAttempt("attempt is incomplete: its manifest is missing or unreadable")
    try:
        info = json.loads((attempt_dir / RESULT_INFO).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise TornAttempt(f"attempt is incomplete: {type(e).__name__} reading its result info") from e
    files = {p.relative_to(folder).as_posix(): p.stat().st_size for p in folder.rglob("*")
             if p.is_file() and not p.is_symlink()}
    keys = [key for chunk in manifest.get("chunks", []) for key in chunk.get("triplets", [])]
    if sorted(keys) != sorted(t.get("key") for t in manifest.get("triplets", [])):
        raise TornAttempt("attempt is incomplete: its manifest's chunks and triplets disagree")
    firsts = {chunk["triplets"][0] for chunk in manifest.get("chunks", []) if chunk.get("triplets")}
    for key in keys:  # every triplet's files, and a chunk's own (its raw arrays) on its first triplet
        need = TRIPLET_FILES + (CHUNK_FILES if key in firsts else ())
        missing = [f for f in need if f"{key}.{f}" not in files]
        if missing:
            raise TornAttempt(f"attempt is incomplete: triplet {key} lacks {', '.join(missing)}")
    archive = attempt_dir / ARCHIVE
    try:
        if archive.stat().st_size != info.get("archive_bytes"):
            raise TornAttempt("attempt is incomplete: the archive's size differs from its result info")
        with tarfile.open(archive, mode="r:") as tar:
            members = {m.name[len(video_id) + 1:]: m.size for m in tar.getmembers() if m.isfile()}
    except (OSError, tarfile.TarError) as e:
        raise TornAttempt(f"attempt is incomplete: its archive cannot be read ({type(e).__name__})") from e
    if members != files:
        diff = sorted(set(members) ^ set(files)) or sorted(k for k in files if members.get(k) != files[k])
        raise TornAttempt(f"attempt is incomplete: archive and files disagree on {', '.join(diff[:5])}")


def publish(attempt_dir: Path, result_dir: Path, video_id: str | None = None) -> None:
    """Atomically make ``attempt_dir`` the job's ``result_dir`` (after :func:`verify_attempt` when
    ``video_id`` is given).

    A ``result/`` can already exist only when an earlier attempt published and then crashed before
    its transaction committed (so the job was run again); it is moved aside first, because rename
    cannot replace a non-empty folder, and removed afterwards.
    """
    if video_id is not None:
        verify_attempt(attempt_dir, video_id)
    old = None
    if result_dir.exists():
        old = result_dir.with_name(f".result.old.{uuid.uuid4().hex[:8]}")
        os.replace(result_dir, old)
    os.replace(attempt_dir, result_dir)
    _fsync_dir(result_dir.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


class AttemptDirError(OSError):
    """The attempt folder cannot be made (storage not writable, full): fails the job at once."""


def make_attempt_dir(work: Path) -> None:
    try:
        try:
            work.mkdir(parents=True, exist_ok=False)
        except FileNotFoundError:  # the empty attempts/ folder was just removed by the previous attempt
            work.mkdir(parents=True, exist_ok=False)
    except FileExistsError:
        # Claim numbers are never reused, so this is a restored or hand-copied data folder: not the
        # storage's fault, and the next claim gets a fresh number (a transient failure).
        raise RuntimeError(f"attempt folder {work.name} already exists; the next attempt uses a new one") from None
    except OSError as e:
        raise AttemptDirError(f"cannot create the job's work folder on the server ({e.strerror or e}); "
                              "the server's data folder is not writable or full") from e


def numbered_dirs(folder: Path) -> list[tuple[int, Path]]:
    try:
        return [(int(p.name), p) for p in folder.iterdir() if p.name.isdigit()]
    except OSError:
        return []


def remove_older(folder: Path, below: int) -> None:
    """Remove ``folder``'s numbered subfolders below ``below`` (dead attempts: killed or canceled
    workers, never a newer attempt, whose number is higher), then ``folder`` itself when empty."""
    for n, old in numbered_dirs(folder):
        if n < below:
            shutil.rmtree(old, ignore_errors=True)
    try:
        folder.rmdir()  # only when empty: a newer attempt's folder stays
    except OSError:
        pass
