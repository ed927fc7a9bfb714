"""Batch processing over many inputs: resumable, failure-isolated, optionally parallel."""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import Callable

from .config import Config
from .errors import is_setup_error
from .fs import is_url
from .io import discover
from .io.errors import InputError
from .memory import available_bytes, usable_cpus
from .pipeline import process_input
from .schema import read_manifest
from .shard import Shard
from .result import InputResult, publish_failed
from .store import assign_ids, clean_partials

log = logging.getLogger(__name__)
JOB_BYTES = 2 << 30  # memory allowed a local job: a 720p input peaks at about 1 GB (bench/bench_pipeline.py)


def describe_error(e: BaseException) -> str:
    """A one-line, human-readable reason for a failed input."""
    if isinstance(e, InputError) or is_setup_error(e):
        return str(e)
    return f"{type(e).__name__}: {e}"


def preflight(cfg: Config) -> None:
    """Raise a set-up error (:data:`~traceforge.errors.SETUP_ERRORS`) before any input is read: an
    unknown or uninstalled tracker or pose backend, or a learned tracker without its weights."""
    from .registry import CAMERAS
    from .tracking import pick_tracker

    tracker = pick_tracker(cfg)
    check = getattr(tracker, "check_ready", None)
    if check is not None:
        check()
    if cfg.pose not in ("auto", "none"):
        entry = CAMERAS.get(cfg.pose)
        hint = entry.install_hint()
        if hint:
            from .deps import MissingDependency

            raise MissingDependency(f"{CAMERAS.kind} backend '{cfg.pose}' is unavailable: {hint}")


def run_one(path: Path, out: Path, video_id: str, cfg: Config, events=None, source_name: str | None = None
            ) -> InputResult:
    """Process one input; any failure becomes a failed manifest, never an exception. ``source_name``:
    what outputs and reasons call the input (a URL, for a local copy of an object)."""
    t0 = time.perf_counter()
    emit = events.put if events is not None else None
    name = source_name or str(path)
    try:
        m = process_input(path, out, video_id, cfg, progress=emit, source_name=source_name)
        res = InputResult(name, video_id, "done", m["n_chunks"], m["n_3d"], m["n_2d"],
                          reason=_two_d_reason(m) or m.get("reason"), n_triplets=m["n_triplets"])
    except Exception as e:  # noqa: BLE001 - a bad video must never stop the batch
        reason = describe_error(e).replace(str(path), name)
        if is_setup_error(e):
            log.error("%s failed: %s", name, reason)
        elif not isinstance(e, InputError):
            log.error("%s failed:\n%s", name, traceback.format_exc())
        publish_failed(out, video_id, name, reason, cfg)
        res = InputResult(name, video_id, "failed", reason=reason)
    res.seconds = time.perf_counter() - t0
    if emit:
        emit({"event": "input", "result": res.__dict__})
    return res


def _two_d_reason(manifest: dict) -> str | None:
    """Why triplets are 2D, for the summary (the most common reason)."""
    from collections import Counter

    reasons = Counter(c["reason"] for c in manifest.get("triplets", []) if c.get("mode") == "2d" and c.get("reason"))
    if not reasons:
        return None
    why, n = reasons.most_common(1)[0]
    return f"2D ({n} triplet{'s' if n > 1 else ''}): {why}"


def plan(paths: list[Path], out: Path, overwrite: bool, shard: Shard | None = None
         ) -> tuple[list[tuple[Path, str]], list[InputResult]]:
    """Inputs to run, and those already complete (skipped); with ``shard``, only that shard's
    (ids are assigned over every input first, so each shard sees the same ids)."""
    inputs = discover([Path(p) for p in paths])
    ids = assign_ids(inputs)
    todo, skipped = [], []
    for p in inputs:
        vid = ids[p]
        if shard is not None and not shard.owns(vid):
            continue
        m = read_manifest(out / vid)
        if not overwrite and m and m.get("status") == "done" and m.get("source") == str(p):
            skipped.append(InputResult(str(p), vid, "skipped", m.get("n_chunks", 0), m.get("n_3d", 0), m.get("n_2d", 0),
                                       n_triplets=m.get("n_triplets", 0)))
        else:
            todo.append((p, vid))
    return todo, skipped


def auto_jobs(n_inputs: int, cfg: Config) -> tuple[int, str]:
    """Processes for ``jobs=0`` and why: one a usable CPU (:func:`~traceforge.memory.usable_cpus`),
    at most one per :data:`JOB_BYTES` of available memory and one an input; one where a learned
    backend's weights are set (each process would load its model onto the same device). On two
    cores a tracker process keeps about 1.5 of them busy, and two processes did 2x 03_blocks.mp4
    plus 2x pstudio.mp4 in 41.7 s against 69.6 s for one (``bench/bench_jobs.py``)."""
    from .backend_config import LearnedConfig

    learned = LearnedConfig.from_env(base=cfg.learned)
    if learned.vggt_weights or learned.cotracker_weights:
        return 1, "learned backend weights are set: one process holds the model"
    cpus, free = usable_cpus(), available_bytes()
    n = min(cpus, max(1, n_inputs))
    why = f"{cpus} usable CPU{'s' if cpus != 1 else ''}"
    if free is not None and free // JOB_BYTES < n:
        n = max(1, int(free // JOB_BYTES))
        why += f", {free / 2**30:.1f} GiB available ({JOB_BYTES >> 30} GiB a job)"
    return n, why


def run_batch(paths: list[Path], out: Path, cfg: Config, jobs: int = 1, overwrite: bool = False,
              on_event: Callable[[dict], None] | None = None, shard: Shard | None = None,
              engine: str = "local", address: str | None = None, num_gpus: float = 0.0) -> list[InputResult]:
    """Process every input under ``paths`` (of ``shard`` only, when given) into ``out``; returns one
    result per input, in order. ``engine="ray"``: one Ray task per input (:mod:`traceforge.ray_engine`)
    on the cluster at ``address`` (None: a local one), instead of ``jobs`` processes; ``num_gpus`` > 0:
    on a pool of Ray actors holding that many GPUs each, so models load once per actor. ``jobs`` 0:
    as many as :func:`auto_jobs` finds room for."""
    preflight(cfg)
    if is_url(out) or any(is_url(p) for p in paths):  # object storage on either side (traceforge.remote)
        todo, skipped, one = _plan_urls(paths, str(out), overwrite, shard, cfg)
        one = partial(one, run=run_one)
    else:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        n = clean_partials(out, shard.owns if shard is not None else None)
        if n:
            log.info("removed %d unfinished output folder(s) from an earlier run", n)
        todo, skipped = plan(paths, out, overwrite, shard)
        one = partial(run_one, out=out, cfg=cfg)
    if on_event:
        on_event({"event": "plan", "todo": len(todo), "skipped": len(skipped)})
    results: list[InputResult] = list(skipped)
    if jobs <= 0 and engine != "ray":
        jobs, why = auto_jobs(len(todo), cfg)
        log.info("%d job%s (%s)", jobs, "s" if jobs != 1 else "", why)
    if engine == "ray":
        from .ray_engine import run_ray

        results.extend(run_ray(todo, one, address, on_event, num_gpus=num_gpus))
    elif jobs <= 1 or len(todo) <= 1:
        q = _Relay(on_event)
        for p, vid in todo:
            results.append(one(p, video_id=vid, events=q))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Manager() as mgr, ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
            q = mgr.Queue()
            futs = [pool.submit(one, p, video_id=vid, events=q) for p, vid in todo]
            while not all(f.done() for f in futs) or not q.empty():
                try:
                    ev = q.get(timeout=0.2)
                except queue.Empty:
                    continue
                if on_event:
                    on_event(ev)
            results.extend(f.result() for f in futs)
    order = {r.path: i for i, r in enumerate(sorted(results, key=lambda r: r.path))}
    return sorted(results, key=lambda r: order[r.path])


def _plan_urls(paths, out: str, overwrite: bool, shard: Shard | None, cfg: Config):
    from .remote import check_urls, plan_urls, runner

    check_urls(paths, out)
    todo, skipped = plan_urls(paths, out, overwrite, shard)
    done = [InputResult(it.source, vid, "skipped", m.get("n_chunks", 0), m.get("n_3d", 0), m.get("n_2d", 0),
                        n_triplets=m.get("n_triplets", 0)) for it, vid, m in skipped]
    return todo, done, runner(out, cfg)


class _Relay:
    """Queue-like adaptor so in-process runs report through the same callback."""

    def __init__(self, fn):
        self.fn = fn

    def put(self, ev: dict) -> None:
        if self.fn:
            self.fn(ev)
