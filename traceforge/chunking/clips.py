"""Assemble the frames of each chunk from a frame stream, holding only what pending chunks need; a
chunk's representative frames."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator

import numpy as np

from ..types import Chunk, Clip, Frame

log = logging.getLogger(__name__)


def _clip(chunk: Chunk, frames: list[Frame], fps: float, after: list[Frame] | None = None) -> Clip:
    depth = None
    if frames[0].depth is not None:
        h, w = frames[0].rgb.shape[:2]
        depth = np.stack([f.depth if f.depth is not None else np.zeros((h, w), np.float32) for f in frames])
    return Clip(
        chunk=chunk,
        frames=np.stack([f.rgb for f in frames]),
        depth=depth,
        indices=np.array([f.index for f in frames]),
        fps=fps,
        times=np.array([f.time for f in frames], dtype=np.float64),
        depth_times=None if depth is None else np.array(
            [f.time if f.depth_time is None else f.depth_time for f in frames], dtype=np.float64),
        after=np.stack([f.rgb for f in after]) if after else None,
    )


def _after(buf: dict[int, Frame], a: int, b: int) -> list[Frame]:
    """The decoded context frames a..b-1 (a frame the decoder skipped is absent)."""
    return [buf[i] for i in range(a, b) if i in buf]


def iter_clips(frames: Iterable[Frame], chunks: Iterable[Chunk], fps: float, min_frames: int = 2,
               context: int = 0) -> Iterator[Clip]:
    """Yield a :class:`Clip` per chunk as soon as its last frame (and its ``context`` following frames,
    ``Clip.after``) has been decoded.

    ``chunks`` must be sorted by start (it may be endless, e.g. fixed windows). Chunks that run past
    the end of the stream are truncated; those left shorter than ``min_frames`` are dropped, as are
    truncated ones contained in a chunk already emitted. Near the end, ``after`` has what is left.
    """
    it = iter(chunks)
    pending: list[Chunk] = []
    nxt = next(it, None)
    buf: dict[int, Frame] = {}
    last_end = -1
    n = 0
    for f in frames:
        n = f.index + 1
        while nxt is not None and nxt.start <= f.index:
            pending.append(nxt)
            nxt = next(it, None)
        if pending and f.index >= min(c.start for c in pending):
            buf[f.index] = f
        done = [c for c in pending if f.index >= c.end - 1 + context]
        ready = []
        for c in done:
            pending.remove(c)
            last_end = max(last_end, c.end)
            ready.append(_clip(c, [buf[i] for i in range(c.start, c.end)], fps, _after(buf, c.end, c.end + context)))
        # Frames no pending chunk needs are dropped before the chunk is handed on, not after its
        # processing: a 720p chunk's frames held twice were a third of the pipeline's peak memory.
        keep_from = min([c.start for c in pending] + ([nxt.start] if nxt is not None else [n]))
        for i in [i for i in buf if i < keep_from]:
            del buf[i]
        while ready:  # popped: the generator holds no chunk it has handed on
            yield ready.pop(0)
    for c in pending:
        end = min(c.end, n)
        if end < c.end and (end - c.start < min_frames or end <= last_end):
            log.info("chunk [%d, %d) has %d frames left at the end of the video: not written",
                     c.start, c.end, max(0, end - c.start))
            continue
        c.end = end
        last_end = max(last_end, end)
        yield _clip(c, [buf[i] for i in range(c.start, end)], fps, _after(buf, end, min(n, end + context)))


KEYFRAME_NAMES = ("start", "mid", "end")


def representative_frames(clip: Clip) -> dict[str, tuple[int, np.ndarray]]:
    """The chunk's three representative frames, written beside it as ``<key>.start.jpg``, ``.mid.jpg``,
    ``.end.jpg`` and shown to the instruction model: ``{"start": (source index, rgb), "mid": ...,
    "end": ...}``, the clip's first, middle (``T // 2``) and last frame."""
    T = len(clip.frames)
    picks = (0, T // 2, T - 1)
    return {name: (int(clip.indices[i]), clip.frames[i]) for name, i in zip(KEYFRAME_NAMES, picks)}
