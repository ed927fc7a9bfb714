"""The per-input pipeline: it only chains the stages.

decode -> chunks -> per chunk: track (all query frames at once) -> depth + pose (once) -> per query
frame: lift -> reference camera -> retime -> instructions -> store (one triplet per query frame).

Chunks come from the sidecar's segments, else from ``cfg.chunk.method``. "events" needs the motion of
every frame before any chunk is known, so it reads the source twice: a first, cheap pass at low
resolution computes the motion signal (:mod:`traceforge.chunking.events`; it keeps no full frame),
then the usual streaming pass assembles each chunk's frames (:func:`~traceforge.chunking.clips.iter_clips`).
The store writes what comes out (:class:`~traceforge.store.VideoWriter`: triplets, chunk extras and
previews, the manifest).
Every reader's ``frames()`` starts again from the first frame when called again.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import geometry as geo
from .assemble import make_triplet
from .camera import pick_camera
from .chunking.clips import iter_clips, representative_frames
from .chunking.segments import from_segments
from .config import Config, ConfigError, to_dict
from .instructions import write_instructions
from .io import open_source
from .io.prefetch import prefetch
from .memory import prefetch_depth, release_freed
from .registry import CHUNKERS, UnknownBackend, chunker_names
from .store import VideoWriter
from .tracking import pick_tracker
from .tracking.schedule import track_chunk, traced_part
from .triplets import local_frames, slice_cameras, slice_tracks, trace_end
from .types import Cameras, Chunk, Clip, Frame, SourceInfo, TripletResult

log = logging.getLogger(__name__)

Progress = Callable[[dict], None]


class Canceled(Exception):
    """Processing was stopped by the caller's cancel check."""


@dataclass
class StageTimer:
    """Seconds spent per stage, summed over chunks."""

    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, t0: float) -> float:
        t = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + t - t0
        return t


def query_points(clip: Clip, cfg: Config) -> np.ndarray:
    """The keypoint grid of a query frame (N, 2) (the same pixels in every frame)."""
    W, H = clip.size
    return geo.grid_points(W, H, cfg.track.grid)


def process_clip(clip: Clip, info: SourceInfo, cfg: Config, tracker, camera, no_camera_reason: str | None,
                 timer: StageTimer, should_cancel: Callable[[], bool] | None = None) -> list[TripletResult]:
    """One chunk: its query frames' grids tracked together (in windows of ``chunk.horizon`` frames,
    :mod:`traceforge.tracking.schedule`), depth and poses once (over the frames some trace reaches,
    :func:`~traceforge.tracking.schedule.traced_part`), then one triplet per query frame
    (:mod:`traceforge.triplets`, :mod:`traceforge.assemble`), each over at most ``chunk.horizon``
    frames. The cancel check runs between the stages too, so a cancel waits for one stage, not a
    whole chunk."""
    frames = local_frames(clip.chunk, cfg)
    clip.queries = tuple(frames)
    grid = query_points(clip, cfg)
    t0 = time.perf_counter()
    tracks = track_chunk(tracker, clip, grid, frames, cfg)
    release_freed()  # the tracker's per-frame data, back before the camera stage allocates its own
    clip, tracks = traced_part(clip, tracks, frames, cfg)
    t0 = timer.add("track", t0)
    _check_cancel(should_cancel)
    cams = camera.estimate(clip, tracks, info.K) if camera is not None else Cameras(ok=False, reason=no_camera_reason)
    t0 = timer.add("camera", t0)
    _check_cancel(should_cancel)
    out = []
    n = len(grid)
    for q, t in enumerate(frames):
        e = trace_end(t, len(clip.frames), cfg.chunk.horizon)
        out.append(make_triplet(clip, info, cfg, q, t, slice_tracks(tracks, q, n, t, e),
                                slice_cameras(cams, q, n, t, e)))
    timer.add("lift", t0)
    return out


def _check_cancel(should_cancel: Callable[[], bool] | None) -> None:
    if should_cancel and should_cancel():
        raise Canceled("canceled")


def plan_chunks(info: SourceInfo, cfg: Config, first_pass: Callable[[], Iterable[Frame]] | None = None
                ) -> tuple[Iterable[Chunk], dict[str, Any]]:
    """The chunks of one input (sorted by start) and a summary of how they were found.

    Given segments win; else the chunker registered as ``cfg.chunk.method``
    (:data:`~traceforge.registry.CHUNKERS`), which may run a pass over ``first_pass()`` (a fresh
    iteration over the whole source) before it cuts.
    """
    if info.segments:
        return from_segments(info.segments, info.instruction), {"method": "sidecar"}
    try:
        chunker = CHUNKERS.create(cfg.chunk.method, cfg)
    except UnknownBackend:
        raise ConfigError(f"chunk.method: unknown chunker {cfg.chunk.method!r}; known: "
                          f"{', '.join(chunker_names())}") from None
    return chunker.plan(info, first_pass)


def add_instructions(results: list[TripletResult], clip: Clip, cfg: Config) -> dict[str, tuple[int, np.ndarray]]:
    """Instructions from the chunk's start, middle and end frames (plus the human ones) into every
    triplet's metadata (a chunk's triplets share them); returns those frames. A failure is recorded in
    the metadata, never raised."""
    frames3 = representative_frames(clip)
    texts, info = write_instructions([f for _, f in frames3.values()], clip.chunk.instructions, cfg.instructions)
    for r in results:
        r.meta["instructions"] = texts
        r.meta.update(info)
        r.meta["keyframes"] = {name: idx for name, (idx, _) in frames3.items()}
    return frames3


def chunk_previews(clip: Clip, results: list[TripletResult]) -> dict[str, bytes]:
    """The chunk's previews, of its first triplet (which spans the whole chunk)."""
    from .preview import preview_files

    r = results[0]
    return preview_files(clip.frames, r.raw, r.meta, r.trace, r.valid)


def process_input(
    path: Path, out_root: Path, video_id: str, cfg: Config,
    progress: Progress | None = None, should_cancel: Callable[[], bool] | None = None,
    source_name: str | None = None, saved_config: dict[str, Any] | None = None,
) -> dict:
    """Process one input into ``out_root/video_id``; returns its manifest.

    ``source_name`` is what the outputs call the input (default: its path; the service passes the
    user's file name, so no server path is published); ``saved_config`` is the config as saved in
    the manifest (default: the resolved ``cfg``; the service masks its operator's settings).
    Raises on bad input (``InputError``) and on :class:`Canceled`; the caller decides how a failure
    is recorded (see :mod:`traceforge.batch`).
    """
    timer = StageTimer()
    t_start = time.perf_counter()
    source = open_source(Path(path), color_topic=cfg.color_topic, depth_topic=cfg.depth_topic)
    writer = VideoWriter(out_root, video_id, cfg.output.jpeg_quality)
    streams: list = []  # frame generators, closed before the source so decode threads stop first
    try:
        info = source.info
        tracker = pick_tracker(cfg)
        camera, why_not = pick_camera(cfg, info)
        n_chunks = 0
        saw_depth = False
        decoded, first = [0], [0]
        ahead = prefetch_depth(info.width, info.height)
        t0 = time.perf_counter()

        def first_pass():  # the event chunker's motion pass (its time is the "events" stage)
            streams.append(_timed(prefetch(source.frames(), ahead), None, first, should_cancel))
            return streams[-1]

        chunks, chunking = plan_chunks(info, cfg, first_pass)
        if chunking["method"] == "events":
            timer.add("events", t0)
        if chunking["method"] == "events" and not chunks:
            clips: Iterable[Clip] = ()  # nothing moved: no second pass
        else:
            frames = _timed(prefetch(source.frames(), ahead), timer, decoded, should_cancel)
            clips = iter_clips(frames, chunks, info.fps, cfg.chunk.min_frames, cfg.chunk.context_frames)
            streams += [clips, frames]
        for clip in clips:
            if should_cancel and should_cancel():
                raise Canceled(f"{path}: canceled")
            if clip.depth is not None and np.any(clip.depth > 0):
                saw_depth = True
            results = process_clip(clip, info, cfg, tracker, camera, why_not, timer, should_cancel)
            for r in results:
                r.meta["video_id"] = video_id
                if source_name is not None:
                    r.meta["source"] = source_name
            t0 = time.perf_counter()
            frames3 = add_instructions(results, clip, cfg)
            t0 = timer.add("instructions", t0)
            writer.write_chunk(n_chunks, results, frames3, chunk_previews(clip, results) if cfg.output.previews else None)
            timer.add("write", t0)
            n_chunks += 1
            if progress:
                progress({"event": "chunk", "video_id": video_id, "chunk": n_chunks, "mode": results[0].mode,
                          "triplets": len(results), "n_3d": sum(r.mode == "3d" for r in results),
                          "frames": [clip.chunk.start, clip.chunk.end], "n_frames": info.n_frames})
            clip = results = frames3 = r = None  # the chunk's frames and arrays (views keep them alive) ...
            release_freed()  # ... back to the system before the next chunk (traceforge.memory)
        note = _check_outcome(path, info, n_chunks, saw_depth, max(decoded[0], first[0]), chunking["method"],
                              cfg.chunk.min_frames)
        return writer.publish_video(
            info, str(path) if source_name is None else source_name, note, chunking, timer.seconds,
            time.perf_counter() - t_start, to_dict(cfg) if saved_config is None else saved_config,
            names_only=source_name is not None)
    except BaseException:
        writer.discard()
        raise
    finally:
        # Closing the generators joins the prefetch thread; only then may the decoder be closed
        # (closing a PyAV container under a decoding thread crashes the process).
        for g in streams:
            g.close()
        source.close()


def _timed(frames, timer: StageTimer | None, count: list[int], should_cancel: Callable[[], bool] | None = None):
    """``frames``, counted, decode time added to ``timer`` (if given), the cancel check every 64 frames.

    Closing this generator closes ``frames`` too (the prefetch thread stops before the source closes).
    """
    it = iter(frames)
    try:
        while True:
            t0 = time.perf_counter()
            try:
                f = next(it)
            except StopIteration:
                return
            finally:
                if timer is not None:
                    timer.add("decode", t0)
            count[0] += 1
            if should_cancel and count[0] % 64 == 0 and should_cancel():
                raise Canceled("canceled")
            yield f
    finally:
        close = getattr(it, "close", None)
        if close:
            close()


def _check_outcome(path: Path, info: SourceInfo, n_chunks: int, saw_depth: bool, n_decoded: int,
                   method: str = "fixed", min_frames: int = 2) -> str | None:
    """Raise for inputs that gave nothing usable; return a note for a complete input without chunks.

    A readable video in which nothing moves is a result, not a failure: it is ``done`` with no
    chunks and says why, so a batch over a dataset does not count still clips as errors.
    """
    from .io.errors import InputError

    if n_chunks == 0:
        why = info.extra.get("decode_error")
        tail = f"; {why}" if why else ""
        if method == "events" and n_decoded >= 2:
            return (f"no motion events found in {n_decoded} frames (camera motion alone does not make an event); "
                    "give segments in a sidecar, or --chunking fixed (chunk.method=\"fixed\") for fixed windows" + tail)
        frames = f"{n_decoded} frame{'s' if n_decoded != 1 else ''}"
        if n_decoded >= max(min_frames, 2):  # frames enough, but no chunk was made of them
            raise InputError(path, f"no chunk could be made of its {frames} ({method} chunking: segments outside "
                                   f"the decoded frames, or each shorter than chunk.min_frames={min_frames})" + tail)
        raise InputError(path, f"too short to make a chunk ({frames} decoded, a chunk needs at least "
                               f"{max(min_frames, 2)}: chunk.min_frames)" + tail)
    if info.has_depth and not saw_depth:
        raise InputError(path, "the depth stream has no valid pixel (all zeros)")
    return None
