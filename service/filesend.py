"""Sending a result file: ``ETag``, ``If-None-Match`` (304) and byte ranges as RFC 9110 has them.

Starlette's :class:`FileResponse` does single and multiple ranges (``multipart/byteranges``,
overlapping ranges merged) but answers 416 as soon as one range of a set starts past the end, and it
ignores ``If-None-Match``. :func:`send_file` adds both: ranges that cannot be satisfied are dropped
from the set (416 only when none is left), and a request whose ``If-None-Match`` matches the file's
current ``ETag`` (or is ``*``) gets 304 with no body.

A result in object storage (``serve --store``) is sent by the same code: its object's size and
modification time stand for the file's ``stat``, and the ranges are read through the object's file
(seek, then ranged reads of what is asked), never by downloading the whole object.
"""

from __future__ import annotations

import os
import re
import stat
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import anyio.to_thread

from fastapi import HTTPException, Request
from fastapi.responses import FileResponse, Response
from starlette.datastructures import Headers
from starlette.types import Receive, Scope, Send

# One range-spec: "first-[last]" or the suffix form "-length" (RFC 9110 section 14.1.1).
_SPEC_RE = re.compile(r"^\s*(?:(\d+)\s*-\s*(\d*)|-\s*(\d+))\s*$", re.ASCII)
# Headers a 304 repeats from the 200 it stands for (RFC 9110 section 15.4.5).
_NOT_MODIFIED_KEEP = ("etag", "last-modified", "cache-control", "content-location", "vary", "accept-ranges")


def _unsatisfiable(spec: str, size: int) -> bool:
    """Whether a well-formed range-spec selects no byte of a ``size``-byte file (malformed ones are
    left for Starlette to judge)."""
    m = _SPEC_RE.match(spec)
    if m is None:
        return False
    if m.group(3) is not None:
        return m.group(3).strip("0") == "" or size == 0
    return _at_least(m.group(1), size)


def _at_least(digits: str, size: int) -> bool:
    """``int(digits) >= size`` without converting thousands of digits (which Python refuses)."""
    digits = digits.lstrip("0") or "0"
    return len(digits) > len(str(size)) or int(digits) >= size


def satisfiable_ranges(header: str, size: int) -> str:
    """``header`` without the ranges of its set that lie past the end, unless that leaves none (then
    the header is returned as it is, and answered 416)."""
    unit, sep, specs = header.partition("=")
    if not sep or unit.strip().lower() != "bytes" or "," not in specs:
        return header
    parts = specs.split(",")
    keep = [p for p in parts if p.strip() and not _unsatisfiable(p, size)]
    if not keep or len(keep) == len(parts):
        return header
    return "bytes=" + ",".join(p.strip() for p in keep)


def etag_matches(if_none_match: str, etag: str) -> bool:
    """RFC 9110 section 13.1.2: ``*``, or any listed tag equal to ``etag`` by weak comparison."""
    if if_none_match.strip() == "*":
        return True
    bare = etag.removeprefix("W/")
    return any(t.strip().removeprefix("W/") == bare for t in if_none_match.split(","))


class _RangeFileResponse(FileResponse):
    """A FileResponse that ignores the unsatisfiable ranges of a range set."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        header = Headers(scope=scope).get("range")
        if header is not None and self.stat_result is not None:
            fixed = satisfiable_ranges(header, self.stat_result.st_size)
            if fixed != header:
                raw = [(k, v) for k, v in scope["headers"] if k.lower() != b"range"]
                scope = dict(scope, headers=[*raw, (b"range", fixed.encode("latin-1"))])
        await super().__call__(scope, receive, send)


class _AsyncObject:
    """An object-storage file (blocking reads) as the async file :class:`FileResponse` reads."""

    def __init__(self, f: Any):
        self.f = f

    async def seek(self, offset: int) -> None:
        await anyio.to_thread.run_sync(self.f.seek, offset)

    async def read(self, n: int) -> bytes:
        return await anyio.to_thread.run_sync(self.f.read, n)

    async def aclose(self) -> None:
        await anyio.to_thread.run_sync(self.f.close)


class _ObjectFileResponse(_RangeFileResponse):
    """A stored object (:class:`traceforge.workers.objstore.ObjectRef`) sent as FileResponse sends a
    file: the same headers, ranges, range sets and 416; reads of 1 MiB (each one ranged GET)."""

    chunk_size = 1 << 20

    def __init__(self, ref: Any, **kw: Any):
        super().__init__(ref.path, **kw)
        self.ref = ref

    @asynccontextmanager
    async def _open_file(self):  # FileResponse's own opener reads a local path
        f = _AsyncObject(await anyio.to_thread.run_sync(self.ref.open))
        try:
            yield f, self.stat_result
        finally:
            with anyio.CancelScope(shield=True):
                await f.aclose()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        ext = scope.get("extensions") or {}
        if "http.response.pathsend" in ext:  # a server's pathsend would look for a local file
            scope = dict(scope, extensions={k: v for k, v in ext.items() if k != "http.response.pathsend"})
        await super().__call__(scope, receive, send)


def _object_stat(ref: Any) -> os.stat_result:
    return os.stat_result((stat.S_IFREG | 0o644, 0, 0, 1, 0, 0, ref.size, ref.mtime, ref.mtime, ref.mtime))


def send_file(request: Request, path: Path | Any, media_type: str, filename: str | None = None) -> Response:
    """``path`` (a local file, or a stored object's reference) as a response to ``request``: 200, 206
    for ranges, 304 for a matching ``If-None-Match``."""
    if isinstance(path, os.PathLike):
        try:
            st = os.stat(path)
        except FileNotFoundError:  # removed (DELETE, or from storage) since the route found it
            raise HTTPException(410, "the file was removed from storage") from None
        response = _RangeFileResponse(path, media_type=media_type, filename=filename, stat_result=st)
    else:
        response = _ObjectFileResponse(path, media_type=media_type, filename=filename, stat_result=_object_stat(path))
    inm = request.headers.get("if-none-match")
    if inm is not None and request.method in ("GET", "HEAD") and etag_matches(inm, response.headers["etag"]):
        kept = {k: v for k, v in response.headers.items() if k in _NOT_MODIFIED_KEEP}
        return Response(status_code=304, headers=kept)
    return response
