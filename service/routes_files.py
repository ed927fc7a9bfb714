"""Result routes: the job's archive (one WebDataset tar, HTTP Range), manifest, triplet files and report."""

from __future__ import annotations

import re
from pathlib import PurePosixPath

from fastapi import APIRouter, Depends, HTTPException, Path, Request
from fastapi.responses import FileResponse, HTMLResponse, Response

from traceforge.workers.jobs import SUCCEEDED, Job
from traceforge.workers.layout import ARCHIVE
from traceforge.schema import MANIFEST

from .deps import current_owner, files_of, owned_job
from .filesend import send_file
from .openapi_responses import file_responses, responses

router = APIRouter(prefix="/v1", tags=["results"])

# A triplet file is "<field>.<ext>" (rgb.jpg, trace.npy, chunk_raw.npz) or "json": no slashes, no "..".
_FILE_RE = re.compile(r"[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*")
_MEDIA = {".jpg": "image/jpeg", ".png": "image/png", ".json": "application/json", ".npy": "application/octet-stream",
          ".npz": "application/octet-stream"}
_FILE_CONTENT = {t: {} for t in sorted(set(_MEDIA.values()))}


def _header(name: str, description: str) -> dict:
    return {"name": name, "in": "header", "required": False, "schema": {"type": "string"}, "description": description}


# Read by send_file from the request; listed so that the OpenAPI document (and the fuzz test) knows them.
_FILE_HEADERS = {"parameters": [
    _header("Range", "bytes=a-b, bytes=a-, bytes=-n or a set of them (206; unsatisfiable ranges of a set are ignored)"),
    _header("If-Range", "an ETag or Last-Modified date: the Range applies only if the file still matches"),
    _header("If-None-Match", "ETags (or *): 304 when one matches the file's current ETag")]}


def _succeeded(request: Request, job_id: str, owner: str) -> Job:
    job = owned_job(request, job_id, owner)
    if job.status != SUCCEEDED:
        raise HTTPException(409, f"job is {job.status}; results exist once it has succeeded")
    return job


@router.head("/jobs/{job_id}/archive", include_in_schema=False)
@router.get("/jobs/{job_id}/archive", response_class=FileResponse, openapi_extra=_FILE_HEADERS,
            summary="all triplets as one tar (WebDataset shard); supports Range and If-None-Match",
            responses=file_responses({"application/x-tar": {}}))
def archive(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    job = _succeeded(request, job_id, owner)
    path = files_of(request).result(job).file(ARCHIVE)
    if path is None:
        raise HTTPException(410, "the job's archive is missing from storage")
    # Built once before publication and never rewritten, so ranges of it are always consistent.
    return send_file(request, path, "application/x-tar", filename=f"{job.video_id}.tar")


@router.get("/jobs/{job_id}/manifest", summary="the job's manifest.json", response_class=FileResponse,
            openapi_extra=_FILE_HEADERS, responses=file_responses({"application/json": {}}))
def manifest(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    job = _succeeded(request, job_id, owner)
    path = files_of(request).result(job).file(f"{job.video_id}/{MANIFEST}")
    if path is None:
        raise HTTPException(410, "the job's manifest is missing from storage")
    return send_file(request, path, "application/json")


@router.get("/jobs/{job_id}/chunks/{k}/{file}", response_class=FileResponse, openapi_extra=_FILE_HEADERS,
            responses=file_responses(_FILE_CONTENT),
            summary="one file of chunk k's first triplet (reference frame = the chunk's start), which also "
                    "carries the chunk's extras: rgb.jpg, depth.png, trace.npy, valid.npy, json, "
                    "chunk_raw.npz (the chunk's raw arrays), start.jpg, mid.jpg, end.jpg, previews")
def chunk_file(request: Request, job_id: str, k: int = Path(ge=0, le=10_000_000), file: str = Path(max_length=64),
               owner: str = Depends(current_owner)) -> Response:
    _check_name(file)
    job = _succeeded(request, job_id, owner)
    result = files_of(request).result(job)
    chunks = (result.manifest() or {}).get("chunks", [])
    if k >= len(chunks):
        raise HTTPException(404, f"job has {len(chunks)} chunk(s); no chunk {k}")
    return _serve(request, result, job.video_id, chunks[k]["triplets"][0], file, f"chunk {k}")


@router.get("/jobs/{job_id}/triplets/{key}/{file}", response_class=FileResponse, openapi_extra=_FILE_HEADERS,
            responses=file_responses(_FILE_CONTENT),
            summary="one file of the triplet with this key (as the manifest lists it): rgb.jpg, depth.png, "
                    "trace.npy, valid.npy or json (and the chunk's files on its first triplet)")
def triplet_file(request: Request, job_id: str, key: str = Path(max_length=96), file: str = Path(max_length=64),
                 owner: str = Depends(current_owner)) -> Response:
    _check_name(file)
    job = _succeeded(request, job_id, owner)
    result = files_of(request).result(job)
    keys = {t["key"] for t in (result.manifest() or {}).get("triplets", [])}
    if key not in keys:  # only keys the manifest names: never a path built from the request
        raise HTTPException(404, f"job has no triplet {key!r} ({len(keys)} triplet(s); see its manifest)")
    return _serve(request, result, job.video_id, key, file, f"triplet {key}")


# No response_class=HTMLResponse: it would document the JSON errors as text/html too.
@router.get("/jobs/{job_id}/report",
            summary="the dataset report of the job's output (`traceforge report`): one self-contained HTML page",
            responses={200: {"content": {"text/html": {}}},
                       **responses(401, 404, 409, 410, 422, 503, s409="not succeeded yet",
                                   s503="the report extra (matplotlib) is not installed")})
def report(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    job = _succeeded(request, job_id, owner)
    result = files_of(request).result(job)
    if result.file(f"{job.video_id}/{MANIFEST}") is None:
        raise HTTPException(410, "the job's output is missing from storage")
    try:
        import matplotlib  # noqa: F401  (the page's figures)
    except ImportError:
        raise HTTPException(503, "the report needs matplotlib: pip install 'traceforge[report]'") from None
    from traceforge.export.report import collect
    from traceforge.export.report_html import render

    # Links go to this API's triplet files (they need the same bearer token as this page).
    try:
        with result.local_folder() as folder:  # the folder itself, or a copy of it from the --store
            data = collect(folder, link=lambda vid, key, fld: f"/v1/jobs/{job_id}/triplets/{key}/{fld}")
            page = render(data, title=f"TraceForge report: job {job_id} ({job.video_id})")
    except FileNotFoundError:
        # Deleted (DELETE, or from storage) while the page was being made: gone, as for the downloads.
        raise HTTPException(410, "the job's output was removed while its report was being made") from None
    return HTMLResponse(page)


def _check_name(file: str) -> None:
    if not _FILE_RE.fullmatch(file):
        raise HTTPException(400, f"invalid file name {file!r}: expected e.g. rgb.jpg, trace.npy or json")


def _serve(request: Request, result, video_id: str, key: str, file: str, what: str) -> Response:
    name = f"{key}.{file}"
    # The name check already rules out separators; the local result also refuses symlinks.
    path = result.file(f"{video_id}/{name}")
    if path is None:
        have = [n[len(key) + 1:] for n in result.names(key)]
        raise HTTPException(404, f"{what} has no file {file!r}; it has: {', '.join(have)}")
    return send_file(request, path, _MEDIA.get(PurePosixPath(name).suffix, "application/octet-stream"))
