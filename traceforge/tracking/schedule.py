"""How a chunk's query grids are tracked over its frames: a bounded horizon and a tracking rate (stage).

**Horizon.** Each query frame's grid is tracked for at most ``chunk.horizon`` frames (the reference
traces 128 frames into the future). Unbounded, a chunk of L frames with a grid every ``stride``
frames costs about L^2 / (2 stride) grid-frames; bounded, the grids are tracked in windows: a window
starts at a query frame, takes the query frames of the next ``horizon / 2`` frames and runs until
the last of them has its ``horizon`` frames, so each frame is in at most three windows and the cost
is linear in the chunk's length. A chunk no longer than the horizon is one window, as before.

**Rate.** A trace is retimed to ``retime.steps`` (32) steps, and a 30 fps chunk of a few seconds holds three
or four times as many frames: tracking every one of them costs in proportion, while the frames
between two tracked ones add little that a straight line between them does not say. With
``track.max_fps`` set, the tracker sees every k-th frame of the chunk (k the smallest step that
brings the clip's rate to at most ``max_fps``) plus every query frame, so each grid still starts on
its own frame; the frames in between take the straight line between their tracked neighbours
(visible where both are, the lower confidence). The camera backends and the lift still see every
frame. It is off by default: under fast hand-held turns it costs accuracy. On fr1_rpy's four
48-frame chunks against motion capture (``tests/tracking/test_tracking_real.py``'s scoring, every
frame scored): every frame tracked 0.955, at end 0.917, delta_avg 0.718, AJ 0.558; at 15 fps (every
second frame) 0.939, 0.943, 0.676, 0.494; at 10 fps 0.885, 0.868, 0.559, 0.386 (the tracker's time
about 0.6x and 0.4x).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import Config
from ..triplets import stacked_queries, trace_end
from ..types import Clip, Tracks


def tracked_frames(T: int, fps: float, max_fps: float, query_frames: np.ndarray) -> np.ndarray:
    """The clip indices to track (sorted): every k-th frame, the query frames and the last frame,
    with k = ceil(fps / max_fps); every frame when ``max_fps`` is 0 or not below ``fps``."""
    if max_fps <= 0 or fps <= max_fps:
        return np.arange(T)
    k = math.ceil(fps / max_fps - 1e-9)
    return np.unique(np.concatenate([np.arange(0, T, k), np.asarray(query_frames, np.int64), [T - 1]]))


def sub_clip(clip: Clip, frames: np.ndarray | slice) -> Clip:
    """The clip's frames ``frames`` (indices, or a slice: views, no copy of a window's frames) as a
    clip of their own (a fresh cache: its neighbours differ)."""
    return dataclasses.replace(
        clip, frames=clip.frames[frames], depth=None if clip.depth is None else clip.depth[frames],
        indices=clip.indices[frames], times=None if clip.times is None else clip.times[frames],
        depth_times=None if clip.depth_times is None else clip.depth_times[frames], cache={}, after=None)


def fill_between(sub: Tracks, frames: np.ndarray, T: int) -> Tracks:
    """Tracks ``sub`` of the clip's frames ``frames`` (sorted, first 0, last T - 1) over all T
    frames: each frame between two tracked ones takes the straight line between them, visible
    where both are, with the lower of their confidences."""
    b = np.searchsorted(frames, np.arange(T), side="left")  # the tracked frame at or after each frame
    b = np.clip(b, 0, len(frames) - 1)
    a = np.where(frames[b] == np.arange(T), b, b - 1)
    fa, fb = frames[a], frames[b]
    w = np.where(fb > fa, (np.arange(T) - fa) / np.maximum(fb - fa, 1), 0.0).astype(np.float32)[:, None, None]
    uv = (1 - w) * sub.uv[a] + w * sub.uv[b]
    vis = sub.vis[a] & sub.vis[b]
    conf = np.where(vis, np.minimum(sub.conf[a], sub.conf[b]), 0.0).astype(np.float32)
    return dataclasses.replace(sub, uv=uv.astype(np.float32), vis=vis, conf=conf)


def track_at_rate(tracker, clip: Clip, queries: np.ndarray, max_fps: float) -> Tracks:
    """``tracker.track(clip, queries)`` (queries (N, 3) rows ``(t, u, v)``), with the clip tracked at
    most ``max_fps`` frames a second (:func:`tracked_frames`) and the frames between filled in."""
    T = len(clip.frames)
    q = np.asarray(queries, np.float64)
    frames = tracked_frames(T, clip.fps, max_fps, np.unique(q[:, 0]).astype(np.int64))
    if len(frames) == T:
        return tracker.track(clip, q)
    local = q.copy()
    local[:, 0] = np.searchsorted(frames, q[:, 0].astype(np.int64))
    sub = tracker.track(sub_clip(clip, frames), local)
    out = fill_between(sub, frames, T)
    k, t = np.arange(len(q)), q[:, 0].astype(np.int64)  # a point's query row is its query, exactly
    out.uv[t, k], out.vis[t, k] = q[:, 1:], True
    return out


def windows(query_frames: list[int], T: int, horizon: int) -> list[tuple[int, int, list[int]]]:
    """``(start, end, queries)`` per window (see the module docstring): clip frames ``[start, end)``
    and the indices into ``query_frames`` (sorted) it tracks; one window of the whole clip when
    ``horizon`` is 0."""
    if horizon <= 0 or T <= horizon:
        return [(0, T, list(range(len(query_frames))))]
    out, i = [], 0
    while i < len(query_frames):
        a = query_frames[i]
        j = i + 1
        while j < len(query_frames) and query_frames[j] < a + max(1, horizon // 2):
            j += 1
        out.append((a, min(T, query_frames[j - 1] + horizon), list(range(i, j))))
        i = j
    return out


def traced_part(clip: Clip, tracks: Tracks, query_frames: list[int], cfg: Config) -> tuple[Clip, Tracks]:
    """The clip and its tracks cut to the frames some query frame's trace reaches, with the frames
    after them as the clip's context (``Clip.after``, ``chunk.context_frames`` of them): all of it
    unless the horizon ends every trace before the chunk does (one query frame in a long chunk).
    The camera backends then estimate the frames a trace needs: a 240-frame chunk with one query
    frame had its last 112 frames registered from no tracks and came out 2D ("camera pose found
    for only 69% of frames")."""
    T = len(clip.frames)
    end = max(trace_end(f, T, cfg.chunk.horizon) for f in query_frames)
    if end >= T:
        return clip, tracks
    n = cfg.chunk.context_frames
    after = clip.frames[end:end + n]  # a view
    if len(after) < n and clip.after is not None and len(clip.after):
        after = np.concatenate([after, clip.after[:n - len(after)]])
    part = dataclasses.replace(sub_clip(clip, slice(0, end)), after=after)
    return part, dataclasses.replace(tracks, uv=tracks.uv[:end], vis=tracks.vis[:end], conf=tracks.conf[:end])


def track_chunk(tracker, clip: Clip, grid: np.ndarray, query_frames: list[int], cfg: Config) -> Tracks:
    """The tracks (T, Q * N) of grid ``grid`` (N, 2) started at each of ``query_frames`` (clip
    indices, sorted), query after query, each over at most ``chunk.horizon`` frames from its own
    (NaN and not visible after), tracked at most ``track.max_fps`` frames a second."""
    T, n = len(clip.frames), len(grid)
    wins = windows(query_frames, T, cfg.chunk.horizon)
    if len(wins) == 1 and wins[0][:2] == (0, T):
        # A cache of its own: the tracker's per-frame data (grey frames, flow: 200 MB for a 720p
        # chunk of 100 frames) is dropped once the chunk is tracked, before its poses are estimated.
        return track_at_rate(tracker, dataclasses.replace(clip, cache={}), stacked_queries(grid, query_frames),
                             cfg.track.max_fps)
    Q = len(query_frames)
    uv = np.full((T, Q * n, 2), np.nan, np.float32)
    vis = np.zeros((T, Q * n), bool)
    conf = np.zeros((T, Q * n), np.float32)
    name = ""
    for a, b, qs in wins:
        part = sub_clip(clip, slice(a, b))
        tr = track_at_rate(tracker, part, stacked_queries(grid, [query_frames[i] - a for i in qs]), cfg.track.max_fps)
        name = tr.tracker
        for k, i in enumerate(qs):
            f = query_frames[i]
            e = trace_end(f, b, cfg.chunk.horizon)
            cols, mine = slice(i * n, (i + 1) * n), slice(k * n, (k + 1) * n)
            uv[f:e, cols], vis[f:e, cols], conf[f:e, cols] = tr.uv[f - a:e - a, mine], tr.vis[f - a:e - a, mine], \
                tr.conf[f - a:e - a, mine]
    return Tracks(uv=uv, vis=vis, tracker=name, conf=conf)

