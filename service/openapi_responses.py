"""The answers each route gives, for the OpenAPI document: every status, with its body's shape.

Routes list their statuses with :func:`responses`; the fuzz test checks each answer against the
document (status, content type, body schema), so a status missing here is a failing test.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class ErrorOut(BaseModel):
    """Every error answer: a message, or for a request that does not validate a list of problems."""

    detail: str | list[dict[str, Any]] = Field(description="what was wrong; validation errors: [{loc, msg, type}]")


_ERR = {"model": ErrorOut}
ERRORS: dict[int, dict[str, Any]] = {
    400: {**_ERR, "description": "bad request (malformed range or page token, invalid file name, upload body stopped)"},
    401: {**_ERR, "description": "missing, invalid or revoked bearer token"},
    404: {**_ERR, "description": "no such job (or not the caller's), chunk, triplet or file"},
    409: {**_ERR, "description": "the job is not in a state that allows this"},
    410: {**_ERR, "description": "the job's files were removed from storage"},
    413: {**_ERR, "description": "upload larger than the limit"},
    415: {**_ERR, "description": "not multipart/form-data, or not a supported video or recording"},
    416: {"description": "no requested range starts before the end (Content-Range: bytes */SIZE)"},
    422: {**_ERR, "description": "invalid parameter, options or form field"},
    503: {**_ERR, "description": "a part the answer needs is unavailable"},
    507: {**_ERR, "description": "the server's storage is full or not writable; nothing was kept, try again later"},
}
# Result files: partial content and If-None-Match.
FILE_STATUSES: dict[int, dict[str, Any]] = {
    206: {"description": "partial content (Range): the range, or multipart/byteranges for several",
          "content": {"application/octet-stream": {}, "multipart/byteranges": {}}},
    304: {"description": "If-None-Match matches the file's ETag: no body"},
}
FILE_ERRORS = (400, 401, 404, 409, 410, 416, 422)


def responses(*codes: int, **described: str) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` for these error ``codes``; ``described`` (``s409="..."``) rewords one."""
    out: dict[int | str, dict[str, Any]] = {c: dict(ERRORS[c]) for c in codes}
    for key, text in described.items():
        out[int(key.removeprefix("s"))]["description"] = text
    return out


def file_responses(content: dict[str, Any]) -> dict[int | str, dict[str, Any]]:
    """A result file's answers: 200 with ``content`` (media type -> {}), 206, 304 and the errors."""
    partial = {**FILE_STATUSES[206], "content": {**content, **FILE_STATUSES[206]["content"]}}
    return {200: {"content": content, "description": "the file"}, 206: partial, 304: FILE_STATUSES[304],
            **responses(*FILE_ERRORS)}
