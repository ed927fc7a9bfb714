"""A batch whose inputs or output are URLs (``s3://bucket/videos/ --out s3://bucket/out/``).

* **Walking.** A prefix is walked like a folder, by the same rules (:func:`traceforge.io.discover`):
  its listing is laid out as empty files in a scratch folder and discovered there, so a TUM folder,
  an image folder and the files that are no inputs are told apart exactly as on disk, and ids are the
  same as for a local copy.
* **Reading.** Each input (with its sidecar) is copied to a scratch folder while it is processed and
  removed after: the readers open paths (PyAV's and OpenCV's decoders, TUM and image folders). One
  input at a time per worker is on local disk, never the batch.
* **Writing.** A video is written locally through the usual atomic writer, then uploaded with its
  manifest last (:func:`traceforge.fs.upload_folder`); done means "manifest present", so a second run
  skips done videos and retries failed ones, as on disk.
* **Faults.** Fetches and uploads ride out a store briefly down (:func:`traceforge.fs.retrying`); an
  input whose store stays away fails alone (its failed manifest uploaded if it can be), never the batch.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from .fs import (StorageError, check_bucket, explain, fetch, is_url, list_files, open_url, read_json, retrying,
                 upload_folder)
from .io import discover
from .result import InputResult, publish_failed
from .schema import MANIFEST, read_manifest
from .shard import Shard
from .store import assign_ids


@dataclass(frozen=True)
class Item:
    """One input: where it is (a URL, or a local path) and, for a URL, its sidecar objects."""

    source: str
    sidecars: tuple[str, ...] = ()


def _walk_url(url: str, scratch: Path) -> tuple[list[Item], list[Path]]:
    """The inputs under ``url`` and their stand-ins in ``scratch`` (for the ids)."""
    fs, root = open_url(url)
    check_bucket(fs, root, url)
    try:
        keys = list_files(fs, root)
    except Exception as e:  # noqa: BLE001 - a listing failure is the user's set-up, in one line
        raise StorageError(explain(url, e)) from None
    if not keys:
        raise StorageError(f"{url}: no such object or prefix")
    base = root.rstrip("/").rsplit("/", 1)[0] if keys == [root] else root.rstrip("/")
    for k in keys:  # the listing as empty files: what discovery looks at is names and kinds only
        p = scratch / k[len(base):].lstrip("/")
        p.parent.mkdir(parents=True, exist_ok=True)
        p.touch()
    found = discover([scratch / root[len(base):].lstrip("/")] if keys == [root] else [scratch])
    have = set(keys)
    items = []
    for p in found:
        key = f"{base}/{p.relative_to(scratch).as_posix()}"
        side = [f"{key}.json"] if p.is_dir() else [key.rsplit(".", 1)[0] + ".json"]
        items.append(Item(fs.unstrip_protocol(key), tuple(fs.unstrip_protocol(s) for s in side if s in have)))
    return items, found


def plan_urls(paths: list, out: str, overwrite: bool, shard: Shard | None):
    """(todo [(item, video_id)], skipped [(item, video_id, manifest)]) for inputs that may be URLs."""
    scratch = Path(tempfile.mkdtemp(prefix="traceforge-walk-"))
    try:
        items, names = [], []
        for i, p in enumerate(paths):
            if is_url(p):
                got, found = _walk_url(str(p), scratch / str(i))
                items += got
                names += found
            else:
                local = discover([Path(p)])
                items += [Item(str(q)) for q in local]
                names += local
        ids = assign_ids(names)  # on the local names: the same ids as for a copy on disk
        pairs = [(it, ids[n]) for it, n in zip(items, names)]
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    pairs = sorted(pairs, key=lambda x: x[0].source)
    if shard is not None:
        pairs = [(it, vid) for it, vid in pairs if shard.owns(vid)]
    todo, skipped = [], []
    for it, vid in pairs:
        m = _manifest(out, vid)
        if not overwrite and m and m.get("status") == "done" and m.get("source") == it.source:
            skipped.append((it, vid, m))
        else:
            todo.append((it, vid))
    return todo, skipped


def _manifest(out: str, vid: str) -> dict | None:
    if not is_url(out):
        return read_manifest(Path(out) / vid)
    fs, root = open_url(out)
    return read_json(fs, f"{root.rstrip('/')}/{vid}/{MANIFEST}")


def check_urls(paths: list, out: str) -> None:
    """A :class:`StorageError` now, before any input, when a bucket (the output's, an input's) cannot be used."""
    for url in dict.fromkeys(str(u) for u in (out, *paths) if is_url(u)):
        fs, root = open_url(url)
        check_bucket(fs, root, url)
        if url != str(out) and not fs.exists(root):
            raise StorageError(f"{url}: no such object or prefix")


def run_item(item: Item, video_id: str, out: str, cfg, events=None, run=None):
    """One input, from wherever it is to wherever the output goes; a failure is a failed manifest.
    ``run``: :func:`traceforge.batch.run_one` (passed in: that module imports this one)."""
    work = Path(tempfile.mkdtemp(prefix="traceforge-item-"))
    try:
        path = Path(item.source)
        if is_url(item.source):
            fs, key = open_url(item.source)
            path = work / "in" / key.rstrip("/").rsplit("/", 1)[-1]
            try:
                retrying(item.source, fetch, fs, key, path)
                for s in item.sidecars:
                    retrying(s, fetch, fs, open_url(s)[1], path.parent / s.rsplit("/", 1)[-1])
            except Exception as e:  # noqa: BLE001 - an unreadable object fails only its input
                return _failed(item, video_id, out, cfg, explain(item.source, e), events)
        local_out = work / "out" if is_url(out) else Path(out)
        res = run(path, local_out, video_id, cfg, events, source_name=item.source)
        if is_url(out):
            try:
                _upload(local_out, out, video_id)
            except Exception as e:  # noqa: BLE001 - no manifest went up: the next run retries this input
                return InputResult(item.source, video_id, "failed", reason=f"upload failed: {explain(out, e)}")
        return res
    except StorageError as e:
        return InputResult(item.source, video_id, "failed", reason=str(e))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _failed(item: Item, video_id: str, out: str, cfg, reason: str, events):
    """A failed manifest for an input that could not even be fetched (written like any other)."""
    work = Path(tempfile.mkdtemp(prefix="traceforge-fail-"))
    try:
        local_out = work if is_url(out) else Path(out)
        publish_failed(local_out, video_id, item.source, reason, cfg)
        if is_url(out):
            _upload(local_out, out, video_id)
    except Exception as e:  # noqa: BLE001 - its manifest did not go up: failed all the same, and retried next run
        reason = f"{reason}; its failed manifest was not uploaded either: {explain(out, e)}"
    finally:
        shutil.rmtree(work, ignore_errors=True)
    res = InputResult(item.source, video_id, "failed", reason=reason)
    if events is not None:
        events.put({"event": "input", "result": res.__dict__})
    return res


def _upload(local_out: Path, out: str, video_id: str) -> None:
    """``local_out/<video_id>`` to ``out/<video_id>``, manifest last, riding out a store briefly down."""
    ofs, root = open_url(out)
    dest = f"{root.rstrip('/')}/{video_id}"
    retrying(ofs.unstrip_protocol(dest), upload_folder, local_out / video_id, ofs, dest)


def runner(out: str, cfg):
    """The picklable ``fn(item, video_id, events)`` a process pool runs."""
    return partial(run_item, out=out, cfg=cfg)
