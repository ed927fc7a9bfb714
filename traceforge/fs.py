"""Object storage (``s3://``, ``gs://``, ``az://`` ...) through fsspec: the few operations a batch needs.

fsspec (and s3fs, gcsfs, adlfs) are imported only when a URL is used, so ``import traceforge`` stays
light. Credentials and the endpoint come from where the file system's own library looks: for S3 the
environment (``AWS_ACCESS_KEY_ID``, ``AWS_PROFILE``, ``AWS_ENDPOINT_URL`` for an S3-compatible server),
``~/.aws``, and fsspec's own configuration. TraceForge never reads, stores or logs them: a manifest
records the object's URL only, and errors are reduced to one line without the client's request details.

Object stores have no rename, so a video's folder is uploaded file by file with ``manifest.json``
last (:func:`upload_folder`): a folder is done when its manifest is present, as on disk.

A store that is briefly unreachable (a restart, a dropped connection, a 5xx answer) is waited out
(:func:`retrying`, up to ``TRACEFORGE_STORAGE_RETRY_S`` seconds, 60 by default) on top of the client's
own few retries, so a batch rides through it instead of failing every input in flight.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Callable, TypeVar

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"  # = traceforge.schema.MANIFEST (that module imports pydantic; this one stays bare)
T = TypeVar("T")
# What a store says when it is down or overloaded, not when the request is wrong: those are waited out.
_TRANSIENT_NAMES = ("EndpointConnectionError", "ConnectionClosedError", "ConnectTimeoutError", "ReadTimeoutError",
                    "ClientConnectorError", "ServerDisconnectedError", "ClientOSError", "FSTimeoutError",
                    "IncompleteRead", "ResponseParserError", "TimeoutError", "ConnectionResetError",
                    "ConnectionRefusedError", "BrokenPipeError")
_TRANSIENT_TEXT = ("ServiceUnavailable", "SlowDown", "InternalError", "Service Unavailable", "Bad Gateway",
                   "Gateway Timeout", "Could not connect to the endpoint")


class StorageError(Exception):
    """Object storage cannot be used as given (no credentials, no bucket, no s3fs): one line, no traceback."""


def is_url(s: object) -> bool:
    """True for ``proto://...`` other than ``file://`` (a local path stays a path)."""
    s = str(s)
    return "://" in s and not s.startswith("file://")


def open_url(url: str, **options):
    """(file system, path without the protocol) for ``url``; a :class:`StorageError` when its
    library is not installed. ``options`` go to the file system (e.g. ``use_listings_cache=False``
    for a long-running process that must see other processes' writes)."""
    try:
        from fsspec.core import url_to_fs

        return url_to_fs(url, **options)
    except ImportError as e:  # fsspec names the package a protocol needs
        proto = url.split("://", 1)[0]
        extra = {"s3": "s3", "gs": "gcs", "gcs": "gcs", "az": "azure", "abfs": "azure"}.get(proto, "s3")
        raise StorageError(f"{proto}:// needs its file system library ({e}); pip install 'traceforge[{extra}]'") from None
    except ValueError as e:
        raise StorageError(f"{url}: {e}") from None


def explain(url: str, e: BaseException) -> str:
    """A storage failure as one line a person can act on (never the request's headers or keys)."""
    name = type(e).__name__
    text = str(e)
    if "NoCredentials" in name or "Unable to locate credentials" in text:
        return (f"{url}: no credentials found (set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, or AWS_PROFILE; "
                "AWS_ENDPOINT_URL for an S3-compatible server)")
    if "NoSuchBucket" in text or "bucket does not exist" in text.lower():
        return f"{url}: no such bucket"
    if isinstance(e, PermissionError) or "AccessDenied" in text or "InvalidAccessKeyId" in text \
            or "SignatureDoesNotMatch" in text:
        return f"{url}: access denied (check the credentials and the bucket's permissions)"
    if isinstance(e, FileNotFoundError):
        return f"{url}: not found"
    if "Could not connect" in text or "ConnectTimeout" in name or "EndpointConnectionError" in name:
        return f"{url}: cannot reach the storage endpoint (AWS_ENDPOINT_URL or the network)"
    return f"{url}: {name}"


def transient(e: BaseException) -> bool:
    """True when ``e`` (or what caused it) says the store is unreachable or overloaded for now."""
    while e is not None:
        if type(e).__name__ in _TRANSIENT_NAMES or any(t in str(e) for t in _TRANSIENT_TEXT):
            return True
        e = e.__cause__ or e.__context__
    return False


def retry_seconds() -> float:
    from .env import env_value

    return max(0.0, env_value("TRACEFORGE_STORAGE_RETRY_S", float, 60.0))


def retrying(what: str, fn: Callable[..., T], *args, seconds: float | None = None) -> T:
    """``fn(*args)``, again after a :func:`transient` failure (0.5 s, doubling to 5 s between tries) for
    up to ``seconds`` (:func:`retry_seconds`); ``fn`` must be safe to run again after a partial run."""
    limit = retry_seconds() if seconds is None else seconds
    t0, delay = time.monotonic(), 0.5
    while True:
        try:
            return fn(*args)
        except Exception as e:  # noqa: BLE001 - re-raised unless transient
            if not transient(e) or time.monotonic() - t0 + delay > limit:
                raise
            log.warning("%s: the store is unreachable for now (%s); trying again in %.1f s", what, type(e).__name__,
                        delay)
            time.sleep(delay)
            delay = min(2 * delay, 5.0)


def check_bucket(fs, path: str, url: str) -> None:
    """Raise a :class:`StorageError` unless the bucket of ``path`` is there and readable."""
    bucket = path.split("/", 1)[0]
    try:
        fs.ls(bucket, refresh=True)
    except Exception as e:  # noqa: BLE001 - every client failure becomes one line
        raise StorageError(explain(url, e)) from None


def list_files(fs, path: str) -> list[str]:
    """Every object at or below ``path`` (no protocol), sorted; ``[path]`` for one object."""
    if fs.isfile(path):
        return [path]
    return sorted(fs.find(path.rstrip("/"), withdirs=False))


def read_json(fs, path: str) -> dict | None:
    """The JSON object at ``path``, or None when absent or unreadable (an unfinished upload)."""
    try:
        return json.loads(fs.cat_file(path))
    except (OSError, ValueError):
        return None


def fetch(fs, path: str, local: Path) -> None:
    """Copy the object or prefix ``path`` to ``local`` (a file, or a folder for a prefix)."""
    if fs.isdir(path):
        local.mkdir(parents=True, exist_ok=True)
        fs.get(path.rstrip("/") + "/", str(local) + "/", recursive=True)
    else:
        local.parent.mkdir(parents=True, exist_ok=True)
        fs.get_file(path, str(local))


def mirror_done(url: str, local: Path) -> Path:
    """Copy the folders under ``url`` (an OUT prefix, or one ``OUT/<video_id>``) that have a manifest
    into ``local``; returns the local counterpart of ``url``. Folders without one are unfinished uploads."""
    fs, root = open_url(url)
    root = root.rstrip("/")
    try:
        if fs.isfile(f"{root}/{MANIFEST}"):
            folders, dest = [root], local / root.rsplit("/", 1)[-1]
        else:
            folders, dest = sorted(p.rsplit("/", 1)[0] for p in fs.glob(f"{root}/*/{MANIFEST}")), local
        for f in folders:
            target = dest if f == root else dest / f.rsplit("/", 1)[-1]
            fetch(fs, f, target)
    except StorageError:
        raise
    except Exception as e:  # noqa: BLE001 - one line for the user
        raise StorageError(explain(url, e)) from None
    if not folders:
        raise StorageError(f"{url}: no output folder with a manifest.json there")
    return dest


def upload_folder(local: Path, fs, path: str) -> None:
    """Publish a finished local video folder at ``path``: an earlier manifest removed first (so a crash
    in between leaves "not done", never an old manifest over new files), every file uploaded, files of an
    earlier run that are not in this one removed, ``manifest.json`` last."""
    path = path.rstrip("/")
    names = sorted(p.name for p in local.iterdir() if p.is_file())
    fs.invalidate_cache(path)  # this process may have listed it before (a retried input, an earlier try)
    old = fs.find(path, withdirs=False) if fs.exists(path) else []
    if f"{path}/{MANIFEST}" in old:
        fs.rm_file(f"{path}/{MANIFEST}")
    for n in names:
        if n != MANIFEST:
            fs.put_file(str(local / n), f"{path}/{n}")
    stale = [p for p in old if p.rsplit("/", 1)[-1] not in names]
    if stale:
        fs.rm(stale)
    fs.put_file(str(local / MANIFEST), f"{path}/{MANIFEST}")
    log.info("uploaded %d files to %s", len(names), fs.unstrip_protocol(path))
