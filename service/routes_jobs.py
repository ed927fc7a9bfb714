"""Job routes: submit (upload), read, list, cancel, retry, delete."""

from __future__ import annotations

import hashlib
import json
import logging
import re
import uuid
from pathlib import Path

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response

from traceforge.workers.jobs import TERMINAL, IdempotencyConflict, Job, NewJob, StateError
from traceforge.workers.layout import incoming_dir

from .deps import current_owner, files_of, in_thread, owned_job, remove_job_files, settings_of, store_of
from .openapi_responses import responses
from .options import JobOptions, OptionsError, parse_options
from .upload import UPLOAD_EXTS, BodyIdleTimeout, Received, StorageFault, UploadError, idle_limited, receive_multipart, \
    safe_name, size_limited, sniff
from .views import JobList, JobOut, Status, decode_page_token, encode_page_token, job_out

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1", tags=["jobs"])

MULTIPART_OVERHEAD = 1 << 20  # headers and boundaries beyond the file and options parts
DRAIN_MAX = 64 << 20  # after rejecting mid-upload, read at most this much more so the client sees the answer
_IDEM_RE = re.compile(r"[\x21-\x7e]{1,255}")

_UPLOAD_BODY = {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
    "type": "object", "required": ["file"], "properties": {
        "file": {"type": "string", "format": "binary",
                 "description": "a video or a ROS 2 recording: "
                                f"{' '.join(sorted({e for exts in UPLOAD_EXTS.values() for e in exts}))}"},
        "options": {"type": "string", "description": "JSON JobOptions: pose, tracker, intrinsics, depth_camera, "
                    "fps, segments, instruction, color_topic, depth_topic, config (unknown fields are rejected)",
                    "example": '{"instruction": "pick up the cup", "intrinsics": {"fx": 500, "fy": 500, '
                               '"cx": 320, "cy": 240}}'}}}}}}}


def _job_response(job: Job, status: int = 200, **headers: str) -> JSONResponse:
    return JSONResponse(job_out(job).model_dump(), status_code=status, headers=headers)


def _video_id(name: str) -> str:
    """The storage contract's one video-id rule (:func:`traceforge.schema.sanitize_id`, a light module)."""
    from traceforge.schema import sanitize_id

    return sanitize_id(Path(name).stem)


@router.post("/jobs", status_code=202, response_model=JobOut, openapi_extra=_UPLOAD_BODY,
             summary="upload a video or recording and queue a job",
             responses=responses(400, 401, 413, 415, 422, 507, s400="the upload body stopped arriving (RequestTimeout)"))
async def create_job(request: Request, owner: str = Depends(current_owner),
                     idempotency_key: str | None = Header(None, description="same key + same body -> same job")
                     ) -> Response:
    s = settings_of(request)
    if idempotency_key is not None and not _IDEM_RE.fullmatch(idempotency_key):
        raise HTTPException(422, "Idempotency-Key must be 1-255 printable ASCII characters")
    limit = s.max_upload_bytes + s.max_options_bytes + MULTIPART_OVERHEAD
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        # Rejected before reading a byte; the connection is closed rather than drained.
        raise HTTPException(413, f"request body of {declared} bytes exceeds the upload limit of "
                                 f"{s.max_upload_bytes} bytes", headers={"Connection": "close"})
    body = size_limited(idle_limited(request.stream(), s.upload_idle_s), limit)
    try:
        got = await receive_multipart(body, request.headers.get("content-type", ""), incoming_dir(s.data_dir),
                                      s.max_upload_bytes, s.max_options_bytes)
    except BodyIdleTimeout as e:
        # Nothing more is coming: answer and close the connection (its body was never completed).
        log.info("upload abandoned: %s", e)
        raise HTTPException(e.status, str(e), headers={"Connection": "close"}) from None
    except UploadError as e:
        drained = 0
        try:
            async for chunk in body:  # let the client finish sending so it reads our answer
                drained += len(chunk)
                if drained > DRAIN_MAX:
                    break
        except Exception:  # noqa: BLE001 - the client went away, went silent, or sent past the limit
            pass
        headers = {"Connection": "close"} if e.status == 413 else None  # the rest of the body is not read
        raise HTTPException(e.status, str(e), headers=headers) from None
    try:
        opts, kind = _validate(got)
        job, created = await in_thread(_store_job, request, owner, got, opts, kind, idempotency_key)
    finally:
        if got.tmp_path is not None:
            got.tmp_path.unlink(missing_ok=True)
    headers = {"Location": f"/v1/jobs/{job.id}"}
    if not created:
        headers["Idempotent-Replayed"] = "true"
    return _job_response(job, 202, **headers)


def _validate(got: Received) -> tuple[JobOptions, str]:
    shown = got.filename or "the upload"
    if got.size == 0:
        raise HTTPException(422, f"{shown}: file is empty")
    kind = sniff(got.head)
    if kind is None:
        raise HTTPException(415, f"{shown}: not a supported video or recording (expected MP4/MOV, MKV/WebM, AVI "
                                 f"or MCAP; the file starts with bytes {got.head[:12].hex(' ')})")
    try:
        return parse_options(got.options), kind
    except OptionsError as e:
        raise HTTPException(422, e.errors) from None


def _store_job(request: Request, owner: str, got: Received, opts: JobOptions, kind: str,
               idem_key: str | None) -> tuple[Job, bool]:
    s = settings_of(request)
    store = store_of(request)
    job_id = uuid.uuid4().hex
    name = safe_name(got.filename, kind)
    files = files_of(request)
    # Files first, row last: a worker can claim the job the moment its row exists.
    assert got.tmp_path is not None
    try:
        input_path = files.save_input(job_id, got.tmp_path, name, opts.sidecar())
        got.tmp_path = None
    except OSError as e:  # jobs/ (or the store) full or read-only: leave nothing behind (the caller removes the upload)
        files.remove_job(job_id)
        fault = StorageFault(e, files.location(job_id))
        raise HTTPException(fault.status, str(fault)) from None
    canonical = opts.canonical()
    idem_hash = hashlib.sha256(f"{got.sha256}\n{json.dumps(canonical, sort_keys=True)}".encode()).hexdigest()
    new = NewJob(id=job_id, owner=owner, input_path=input_path, input_name=name,
                 input_bytes=got.size, video_id=_video_id(name), options=canonical, max_attempts=s.max_attempts,
                 idem_key=idem_key, idem_hash=idem_hash)
    try:
        job, created = store.create_job(new)
    except IdempotencyConflict as e:
        files.remove_job(job_id)
        raise HTTPException(422, str(e)) from None
    except BaseException:
        files.remove_job(job_id)
        raise
    if not created:
        files.remove_job(job_id)
        return job, False
    store.add_counter("bytes_uploaded", got.size)
    store.add_counter("uploads", 1)
    log.info("job %s queued for %s: %s (%d bytes)", job.id, owner, name, got.size)
    return job, True


@router.get("/jobs", response_model=JobList, summary="the caller's jobs, newest first",
            responses=responses(400, 401, 422, s400="page_token is not one this API issued"))
def list_jobs(request: Request, owner: str = Depends(current_owner), status: Status | None = None,
              page_size: int | None = Query(None, ge=1, le=200), page_token: str | None = None) -> JobList:
    s = settings_of(request)
    size = min(page_size or s.default_page_size, s.max_page_size)
    before = None
    if page_token:
        try:
            before = decode_page_token(page_token)
        except ValueError:
            raise HTTPException(400, "invalid page_token (use the next_page_token of a previous page)") from None
    jobs = store_of(request).list_jobs(owner, status, size + 1, before)
    nxt = encode_page_token(jobs[size - 1].seq) if len(jobs) > size else None
    return JobList(jobs=[job_out(j) for j in jobs[:size]], next_page_token=nxt)


@router.get("/jobs/{job_id}", response_model=JobOut, summary="one job's status and progress",
            responses=responses(401, 404, 422))
def get_job(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    return _job_response(owned_job(request, job_id, owner))


@router.get("/jobs/{job_id}/events", summary="the job's audit trail (claims, lease expiries, retries...)",
            responses=responses(401, 404, 422))
def job_events(request: Request, job_id: str, owner: str = Depends(current_owner)) -> dict:
    from .views import iso

    owned_job(request, job_id, owner)
    evs = store_of(request).events(job_id)
    return {"events": [dict(e, at=iso(e["at"])) for e in evs]}


@router.post("/jobs/{job_id}:cancel", response_model=JobOut, summary="stop a queued or running job",
             responses=responses(401, 404, 409, 422, s409="already finished"))
def cancel_job(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    job = owned_job(request, job_id, owner)
    if job.status in TERMINAL:
        raise HTTPException(409, f"job is already {job.status}")
    job = store_of(request).cancel(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return _job_response(job)


@router.post("/jobs/{job_id}:retry", status_code=202, response_model=JobOut,
             summary="queue a failed or canceled job again",
             responses=responses(401, 404, 409, 422, s409="not failed or canceled, or its input is gone"))
def retry_job(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    job = owned_job(request, job_id, owner)
    if job.status in ("failed", "canceled") and not files_of(request).input_exists(job):
        raise HTTPException(409, "the job's input file is gone; submit it again")
    try:
        job = store_of(request).retry(job_id)
    except StateError as e:
        raise HTTPException(409, str(e)) from None
    if job is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return _job_response(job, 202, Location=f"/v1/jobs/{job.id}")


@router.delete("/jobs/{job_id}", status_code=204, summary="cancel the job if needed and delete it and its files",
               responses=responses(401, 404, 422))
def delete_job(request: Request, job_id: str, owner: str = Depends(current_owner)) -> Response:
    owned_job(request, job_id, owner)
    store = store_of(request)
    store.cancel(job_id)  # a running worker notices at its next heartbeat or cancel check
    store.delete(job_id)
    remove_job_files(request, job_id)
    return Response(status_code=204)
