"""Receiving an upload: stream the multipart body to disk, sniff what it is, name it safely.

The body is parsed incrementally (``python_multipart``) as it arrives; the ``file`` part goes
straight into a temporary file under ``DATA/incoming/`` while its size and SHA-256 are counted, so
an upload is never held in memory and an oversized one is cut off at the limit (413). A body that
stops arriving before its end is given up after an idle time (400 ``RequestTimeout``).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import unicodedata
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import anyio
from python_multipart.multipart import MultipartParser, parse_options_header

log = logging.getLogger(__name__)

MAX_HEADER_BYTES = 16 * 1024
MAX_BOUNDARY_BYTES = 256  # python_multipart's limit (RFC 2046 asks for at most 70)
SNIFF_BYTES = 64
MCAP_MAGIC = b"\x89MCAP0\r\n"
EBML_MAGIC = b"\x1a\x45\xdf\xa3"
# Top-level QuickTime atoms an old .mov may start with instead of "ftyp".
_QT_ATOMS = {b"ftyp", b"moov", b"mdat", b"wide", b"free", b"skip", b"pnot"}


class UploadError(Exception):
    """A request the API rejects; ``status`` is the HTTP status code."""

    def __init__(self, status: int, message: str):
        self.status = status
        super().__init__(message)


class BodyIdleTimeout(UploadError):
    """No byte of the request body arrived for the idle time: the client stalled or went silent."""

    def __init__(self, idle_s: float, received: int):
        super().__init__(400, f"RequestTimeout: no data of the request body arrived for {idle_s:g} s "
                              f"(after {received} bytes); the upload was abandoned, send it again")


class StorageFault(UploadError):
    """The server's storage refused the upload (full, read-only, not permitted): 507, the server's
    fault, not the client's. The operator gets the path and the error in the log; the client gets
    neither path nor blame."""

    def __init__(self, e: OSError, where: Path):
        log.error("cannot store an upload under %s: %s", where, e)
        super().__init__(507, f"the server cannot store the upload right now ({e.strerror or type(e).__name__}); "
                              "nothing was kept; try again later, or tell the server's operator")


async def size_limited(body: AsyncIterator[bytes], limit: int) -> AsyncIterator[bytes]:
    """``body``, raising 413 once more than ``limit`` bytes arrived. Every byte counts, the multipart
    preamble and epilogue (which the parser skips) included: a chunked body declares no length."""
    received = 0
    async for chunk in body:
        received += len(chunk)
        if received > limit:
            raise UploadError(413, f"request body exceeds the upload limit ({limit} bytes with the form's overhead)")
        yield chunk


async def idle_limited(body: AsyncIterator[bytes], idle_s: float) -> AsyncIterator[bytes]:
    """``body``, raising :class:`BodyIdleTimeout` when the next chunk takes longer than ``idle_s``."""
    it = body.__aiter__()
    received = 0
    while True:
        try:
            with anyio.fail_after(idle_s):
                chunk = await it.__anext__()
        except StopAsyncIteration:
            return
        except TimeoutError:
            raise BodyIdleTimeout(idle_s, received) from None
        received += len(chunk)
        yield chunk


@dataclass
class Received:
    """What the body held: the file (on disk) and the raw ``options`` field."""

    tmp_path: Path | None = None
    filename: str | None = None
    size: int = 0
    sha256: str = ""
    head: bytes = b""
    options: bytes | None = None


def sniff(head: bytes) -> str | None:
    """The container from a file's first bytes: "mp4" (ISO BMFF/QuickTime), "mkv"/"webm" (EBML),
    "avi" (RIFF AVI), "mcap", or None."""
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if len(head) >= 8 and head[4:8] in _QT_ATOMS:
        return "mp4"
    if head.startswith(EBML_MAGIC):
        return "webm" if b"webm" in head[:SNIFF_BYTES] else "mkv"
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "avi"
    return None


# The file names a sniffed container may keep, first the one given otherwise. Each must be a registered
# reader's extension (traceforge.io.readers, which this light process does not import: its readers load
# cv2); tests/service/test_service_formats.py checks that.
UPLOAD_EXTS = {"mp4": (".mp4", ".mov"), "mkv": (".mkv", ".webm"), "webm": (".webm", ".mkv"),
               "avi": (".avi",), "mcap": (".mcap",)}


def safe_name(raw: str | None, kind: str) -> str:
    """A file name safe to create under the job folder, whose extension matches the content.

    Only the last path component survives (``../../etc/passwd`` -> ``passwd``, ``C:\\x\\y.mp4`` ->
    ``y.mp4``); anything outside ``[A-Za-z0-9._-]`` becomes ``_``; leading dots are dropped (no hidden
    files, no ``..``); the length is capped. The readers pick a decoder by extension, so a name whose
    extension disagrees with the sniffed content gets the right one appended.
    """
    base = re.split(r"[\\/]", unicodedata.normalize("NFKC", raw or ""))[-1]
    base = re.sub(r"[^A-Za-z0-9._-]", "_", base).lstrip(".")[:120] or "upload"
    stem, ext = os.path.splitext(base)
    if ext.lower() not in UPLOAD_EXTS[kind]:
        stem, ext = base, UPLOAD_EXTS[kind][0]
    stem = stem.strip("._-") or "upload"
    return f"{stem}{ext.lower()}"


async def receive_multipart(body: AsyncIterator[bytes], content_type: str, incoming: Path, max_file_bytes: int,
                            max_field_bytes: int) -> Received:
    """Parse a ``multipart/form-data`` body with fields ``file`` and ``options``.

    Raises :class:`UploadError`: 415 not multipart, 413 file too large, 422 malformed, unknown or
    duplicate fields, 400 (:class:`BodyIdleTimeout`) from an idle-limited ``body``. On error the temporary file is removed.
    """
    ctype, params = parse_options_header(content_type)
    if ctype != b"multipart/form-data" or b"boundary" not in params:
        raise UploadError(415, "POST /v1/jobs takes multipart/form-data with a 'file' field (and optional 'options')")
    if not 1 <= len(params[b"boundary"]) <= MAX_BOUNDARY_BYTES:
        raise UploadError(415, f"the multipart/form-data boundary must be 1 to {MAX_BOUNDARY_BYTES} characters, "
                               f"not {len(params[b'boundary'])}")
    got = Received()
    state: dict = {"name": None, "filename": None, "hdr_field": b"", "hdr_value": b"", "headers": {},
                   "buf": None, "file": None, "hash": None, "error": None}
    try:
        incoming.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise StorageFault(e, incoming) from None

    def on_part_begin() -> None:
        state.update(name=None, filename=None, headers={}, buf=None)

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["hdr_field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["hdr_value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["hdr_field"].decode("latin-1").lower()] = state["hdr_value"]
        state["hdr_field"] = state["hdr_value"] = b""

    def on_headers_finished() -> None:
        _, disp = parse_options_header(state["headers"].get("content-disposition", b""))
        name = disp.get(b"name", b"").decode("utf-8", "replace")
        state["name"] = name
        if name == "file":
            if got.tmp_path is not None:
                raise UploadError(422, "more than one 'file' field; send one file per job")
            raw_fn = disp.get(b"filename")
            got.filename = raw_fn.decode("utf-8", "replace") if raw_fn is not None else None
            got.tmp_path = incoming / f".{uuid.uuid4().hex}.part"
            state["file"] = open(got.tmp_path, "wb")
            state["hash"] = hashlib.sha256()
        elif name == "options":
            if got.options is not None:
                raise UploadError(422, "duplicate field 'options'; send one JSON object in a single 'options' field")
            state["buf"] = bytearray()
        else:
            raise UploadError(422, f"unknown form field {name!r}; expected 'file' and optionally 'options'")

    def on_part_data(data: bytes, start: int, end: int) -> None:
        chunk = data[start:end]
        if state["name"] == "file":
            if len(got.head) < SNIFF_BYTES:
                got.head += chunk[: SNIFF_BYTES - len(got.head)]
            got.size += len(chunk)
            if got.size > max_file_bytes:
                raise UploadError(413, f"file is larger than the limit of {max_file_bytes} bytes")
            state["file"].write(chunk)
            state["hash"].update(chunk)
        else:
            state["buf"] += chunk
            if len(state["buf"]) > max_field_bytes:
                raise UploadError(413, f"'options' is larger than {max_field_bytes} bytes")

    def on_part_end() -> None:
        if state["name"] == "file" and state["file"] is not None:
            state["file"].close()
            state["file"] = None
            got.sha256 = state["hash"].hexdigest()
        elif state["name"] == "options":
            got.options = bytes(state["buf"])

    callbacks = {"on_part_begin": on_part_begin, "on_header_field": on_header_field,
                 "on_header_value": on_header_value, "on_header_end": on_header_end,
                 "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
                 "on_part_end": on_part_end}
    try:
        parser = MultipartParser(params[b"boundary"], callbacks, max_header_size=MAX_HEADER_BYTES)  # type: ignore[arg-type]
        async for chunk in body:
            parser.write(chunk)
        parser.finalize()
        if state["file"] is not None:
            raise UploadError(422, "the multipart body ended inside the 'file' part (upload cut short?)")
    except UploadError:
        _discard(state, got)
        raise
    except OSError as e:  # writing the file: the disk is full or read-only, no fault of the client's
        _discard(state, got)
        raise StorageFault(e, incoming) from None
    except Exception as e:  # noqa: BLE001 - any parser failure is the client's malformed body
        _discard(state, got)
        raise UploadError(422, f"malformed multipart body: {e}") from e
    if got.tmp_path is None:
        raise UploadError(422, "missing form field 'file' (the video or .mcap recording)")
    return got


def _discard(state: dict, got: Received) -> None:
    if state.get("file") is not None:
        try:
            state["file"].close()  # on a full disk, flushing the rest fails again
        except OSError:
            pass
    if got.tmp_path is not None:
        try:
            got.tmp_path.unlink(missing_ok=True)
        except OSError:  # a read-only folder: the file could not have been made either
            pass
        got.tmp_path = None
