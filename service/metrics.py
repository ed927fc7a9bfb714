"""``GET /metrics``: Prometheus text exposition built from the job store.

Everything comes from the store (not from this process's memory), so several API processes behind
a load balancer report the same numbers and a restart loses nothing. The endpoint is open like
``/healthz``: it shows aggregates over all owners (counts, bytes, seconds), never job ids, names or
owners.
"""

from __future__ import annotations

from traceforge.workers.jobs import STATUSES, JobStore

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _line(name: str, value: float, labels: dict[str, str] | None = None) -> str:
    lab = ""
    if labels:
        lab = "{" + ",".join(f'{k}="{v}"' for k, v in sorted(labels.items())) + "}"
    if isinstance(value, float) and not value.is_integer():
        return f"{name}{lab} {value!r}"
    return f"{name}{lab} {int(value)}"


def render_metrics(store: JobStore) -> str:
    counts = store.counts()
    counters = store.counters()
    out = ["# HELP traceforge_jobs Jobs in the store by status.", "# TYPE traceforge_jobs gauge"]
    out += [_line("traceforge_jobs", counts.get(s, 0), {"status": s}) for s in STATUSES]
    out += ["# HELP traceforge_queue_depth Jobs waiting for a worker (queued, including retries in backoff).",
            "# TYPE traceforge_queue_depth gauge", _line("traceforge_queue_depth", counts.get("queued", 0))]
    out += ["# HELP traceforge_uploaded_bytes_total Bytes received in accepted uploads.",
            "# TYPE traceforge_uploaded_bytes_total counter",
            _line("traceforge_uploaded_bytes_total", counters.get("bytes_uploaded", 0.0)),
            "# HELP traceforge_uploads_total Accepted uploads (new jobs from POST /v1/jobs).",
            "# TYPE traceforge_uploads_total counter", _line("traceforge_uploads_total", counters.get("uploads", 0.0)),
            "# HELP traceforge_jobs_succeeded_total Jobs that succeeded (each counted once).",
            "# TYPE traceforge_jobs_succeeded_total counter",
            _line("traceforge_jobs_succeeded_total", counters.get("jobs_succeeded", 0.0)),
            "# HELP traceforge_chunks_total Chunks written by succeeded jobs.",
            "# TYPE traceforge_chunks_total counter", _line("traceforge_chunks_total", counters.get("chunks", 0.0)),
            "# HELP traceforge_triplets_total Triplets (one per query frame of a chunk) written by succeeded jobs.",
            "# TYPE traceforge_triplets_total counter",
            _line("traceforge_triplets_total", counters.get("triplets", 0.0))]
    out += ["# HELP traceforge_job_seconds Pipeline wall time of succeeded jobs.", "# TYPE traceforge_job_seconds summary",
            _line("traceforge_job_seconds_sum", counters.get("job_seconds_sum", 0.0)),
            _line("traceforge_job_seconds_count", counters.get("job_seconds_count", 0.0))]
    stages = sorted(k.split(":", 1)[1] for k in counters if k.startswith("stage_seconds_sum:"))
    out += ["# HELP traceforge_stage_seconds Seconds per pipeline stage, summed over chunks, per succeeded job.",
            "# TYPE traceforge_stage_seconds summary"]
    for st in stages:
        out.append(_line("traceforge_stage_seconds_sum", counters[f"stage_seconds_sum:{st}"], {"stage": st}))
        out.append(_line("traceforge_stage_seconds_count", counters.get(f"stage_seconds_count:{st}", 0.0), {"stage": st}))
    return "\n".join(out) + "\n"
