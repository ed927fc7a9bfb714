"""``traceforge submit``: queue local inputs as jobs (no upload) and follow the batch to its end.

The jobs reference the inputs where they are (absolute paths, owner ``local``), so every worker
must be able to read those paths: on one machine that is automatic, with several machines the
inputs must be on the shared storage, mounted at the same path everywhere.
"""

from __future__ import annotations

import logging
import time
import uuid
from pathlib import Path
from typing import Any

from traceforge.workers.jobs import TERMINAL, Job, JobStore, NewJob
from traceforge.workers.layout import JobPaths

log = logging.getLogger(__name__)

LOCAL_OWNER = "local"


def _size(p: Path) -> int:
    if p.is_file():
        return p.stat().st_size
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else 0


def load_partial_config(path: Path | None) -> dict[str, Any] | None:
    """A ``--config`` file as a partial dict that travels with the jobs; it may hold only what a job may
    set (:mod:`traceforge.job_config`: chunking, thresholds, retiming, previews). Endpoints, models and
    paths belong in the workers' own ``--config``."""
    if path is None:
        return None
    from traceforge.config import from_dict, read_config_dict
    from traceforge.job_config import check_job_config

    data = read_config_dict(Path(path))
    check_job_config(data)  # raises ConfigError naming the refused key
    from_dict(data)
    return data


def submit_paths(store: JobStore, paths: list[Path], options: dict[str, Any], max_attempts: int) -> tuple[str, list[Job]]:
    """One queued job per input under ``paths`` (as ``traceforge process`` finds them); returns
    ``(batch id, jobs)``. Video ids follow ``traceforge process``'s rule, unique within the batch."""
    from traceforge.io import discover
    from traceforge.store import assign_ids

    inputs = discover([Path(p) for p in paths])
    ids = assign_ids(inputs)
    batch = f"b-{uuid.uuid4().hex[:12]}"
    jobs = []
    for p in inputs:
        new = NewJob(id=uuid.uuid4().hex, owner=LOCAL_OWNER, input_path=str(p.resolve()), input_name=p.name,
                     input_bytes=_size(p), video_id=ids[p], options=options, max_attempts=max_attempts,
                     uploaded=False, batch=batch)
        jobs.append(store.create_job(new)[0])
    return batch, jobs


def wait_batch(store: JobStore, batch: str, total: int, poll_s: float = 0.5) -> list[Job]:
    """Show the batch's progress (stderr) until every job has ended; returns the final jobs."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console)
    with prog:
        task = prog.add_task("jobs", total=total, info="")
        while True:
            jobs = store.list_jobs(LOCAL_OWNER, batch=batch, limit=max(total, 1))
            done = [j for j in jobs if j.status in TERMINAL]
            running = [j for j in jobs if j.status == "running"]
            info = ", ".join(f"{j.video_id} {j.progress:.0%}" for j in running[:3])
            prog.update(task, completed=len(done), info=f"{len(running)} running {info}".strip())
            if len(done) >= total:
                return sorted(jobs, key=lambda j: j.seq)
            time.sleep(poll_s)


def print_summary(jobs: list[Job], data_dir: Path) -> int:
    """A table of the batch's outcome (stdout); returns the exit status (1 if any job did not succeed)."""
    import sys

    from rich.console import Console
    from rich.table import Table

    table = Table(title="traceforge submit")
    for col in ("input", "job", "status", "chunks", "3D", "2D", "result / reason"):
        table.add_column(col, overflow="fold")
    for j in jobs:
        style = {"succeeded": "green", "failed": "red", "canceled": "yellow"}.get(j.status, "cyan")
        where = str(JobPaths(Path(data_dir), j.id).video_dir(j.video_id)) if j.status == "succeeded" else (j.error or "")
        table.add_row(j.input_name, j.id[:12], f"[{style}]{j.status}[/{style}]", str(j.chunks), str(j.chunks_3d),
                      str(j.chunks_2d), where)
    out = Console(width=None if sys.stdout.isatty() else 160)
    out.print(table)
    ok = sum(j.status == "succeeded" for j in jobs)
    out.print(f"{ok} of {len(jobs)} jobs succeeded")
    return 0 if jobs and ok == len(jobs) else 1
