"""How a chunk's query grids are tracked over its frames: a bounded horizon and a tracking rate (stage).

**Horizon.** Each query frame's grid is tracked for at most ``chunk.horizon`` frames (the reference
traces 128 frames into the future). Unbounded, a chunk of L frames with a grid every ``stride``
frames costs about L^2 / (2 stride) grid-frames; bounded, the grids are tracked in windows: a window
starts at a query frame, takes the query frames of the next ``horizon / 2`` frames and runs until
the last of them has its ``horizon`` frames, so each frame is in at most three windows and the cost
is linear in the chunk's length. A chunk no longer than the horizon is one window, as before.

**Rate.** A trace is retimed to ``retime.steps`` (32) steps, and a 30 fps chunk of a few seconds holds three
or four times as many frames: tracking every one of them costs in proportion, while a frame in
which little moved adds little that the straight line between its neighbours does not say. With
``track.step_px`` set, the tracker skips frames where the image barely moves
(:func:`adaptive_frames`): a coarse probe (:func:`motion_px`, a dense flow at 160 px, about 1 ms a
frame) measures each frame's motion as the 99th percentile of its flow's length in the tracker's
working pixels, and a frame is skipped while the motion from the last tracked frame through the
one after it stays within ``step_px``, at most ``track.max_step`` frames; the query frames and the
last frame are always tracked, so each grid still starts on its own frame. The frames in between
take the straight line between their tracked neighbours (the visibility of the nearer one). The
camera backends and the lift still see every frame. A fast hand-held turn (fr1_rpy: 6-35 px a
frame) is tracked at every frame; a camera at rest with a hand at work (03_blocks.mp4) at about
two thirds of them. It is off by default. Measured at 12 px against every frame, same runs: the
default pipeline on 03_blocks.mp4 29.3 -> 22.3 s, pstudio.mp4 7.7 -> 4.5 s, redkitchen_tum 7.5 ->
5.8 s; fr1_rpy's four chunks delta_avg 0.718 -> 0.719, its 17 windows tracked / at end / delta_avg
0.919 / 0.836 / 0.686 -> 0.923 / 0.837 / 0.689, the static-camera background test as before. But
the synthetic scenes, whose object starts slowly, lose: the hard scene's re-found share 0.90 ->
0.72 and its turning box 0.99 -> 1.83 px at the end, a plain box face slid before a camera at rest
4.4 -> 55 px (``tests/tracking/test_tracking_synthetic.py``). The tracker's layers and re-finding
continue their models frame by frame: a plain wall's plane takes three Gauss-Newton steps a frame
from its grid's reference frame on, so skipping frame 5 alone of the hard scene moves the wall's
carried points (1.6-3.4 px off either way in frames 11-20) across the re-found test's 2 px, and 40
of its re-finds (all on the static scene) are lost: 0.90 -> 0.80. At 2-3 px every figure holds and
nothing is saved.

``track.max_fps`` instead tracks every k-th frame whatever moves (k the smallest step that brings
the clip's rate to at most ``max_fps``), plus every query frame. It is off by default: under fast
hand-held turns it costs accuracy. On fr1_rpy's four
48-frame chunks against motion capture (``tests/tracking/test_tracking_real.py``'s scoring, every
frame scored): every frame tracked 0.955, at end 0.917, delta_avg 0.718, AJ 0.558; at 15 fps (every
second frame) 0.939, 0.943, 0.676, 0.494; at 10 fps 0.885, 0.868, 0.559, 0.386 (the tracker's time
about 0.6x and 0.4x).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ..config import Config, TrackConfig
from ..triplets import stacked_queries, trace_end
from ..types import Clip, Tracks


def tracked_frames(T: int, fps: float, max_fps: float, query_frames: np.ndarray) -> np.ndarray:
    """The clip indices to track (sorted): every k-th frame, the query frames and the last frame,
    with k = ceil(fps / max_fps); every frame when ``max_fps`` is 0 or not below ``fps``."""
    if max_fps <= 0 or fps <= max_fps:
        return np.arange(T)
    k = math.ceil(fps / max_fps - 1e-9)
    return np.unique(np.concatenate([np.arange(0, T, k), np.asarray(query_frames, np.int64), [T - 1]]))


class Picked:
    """Some frames of an array, picked without a copy: what a tracker reads of ``Clip.frames``
    (``len``, ``[t]``, iteration, ``shape``, ``np.asarray``). A copy of 200 frames at 720p is 550 MB."""

    def __init__(self, frames: np.ndarray, idx: np.ndarray):
        self.base, self.idx = frames, np.asarray(idx, np.int64)

    def __len__(self) -> int:
        return len(self.idx)

    def __getitem__(self, t):
        return self.base[self.idx[t]]

    def __iter__(self):
        return (self.base[i] for i in self.idx)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.idx), *self.base.shape[1:])

    def __array__(self, dtype=None, copy=None):
        out = self.base[self.idx]
        return out if dtype is None else out.astype(dtype)


def sub_clip(clip: Clip, frames: np.ndarray | slice) -> Clip:
    """The clip's frames ``frames`` (indices, picked without a copy, or a slice: views) as a clip of
    its own (a fresh cache: its neighbours differ)."""
    rgb = clip.frames[frames] if isinstance(frames, slice) else Picked(clip.frames, frames)
    return dataclasses.replace(
        clip, frames=rgb, depth=None if clip.depth is None else clip.depth[frames],
        indices=clip.indices[frames], times=None if clip.times is None else clip.times[frames],
        depth_times=None if clip.depth_times is None else clip.depth_times[frames], cache={}, after=None)


def fill_between(sub: Tracks, frames: np.ndarray, T: int) -> Tracks:
    """Tracks ``sub`` of the clip's frames ``frames`` (sorted, first 0, last T - 1) over all T
    frames: each frame between two tracked ones takes the straight line between them and the
    visibility of the nearer one (of the later on a tie: a point seen again, or covered, in a gap
    changes halfway through it), with the lower of their confidences where both are visible."""
    b = np.searchsorted(frames, np.arange(T), side="left")  # the tracked frame at or after each frame
    b = np.clip(b, 0, len(frames) - 1)
    a = np.where(frames[b] == np.arange(T), b, b - 1)
    fa, fb = frames[a], frames[b]
    w = np.where(fb > fa, (np.arange(T) - fa) / np.maximum(fb - fa, 1), 0.0).astype(np.float32)[:, None, None]
    uv = (1 - w) * sub.uv[a] + w * sub.uv[b]
    near = np.where(w[:, 0, 0] < 0.5, a, b)
    vis = sub.vis[near] & np.all(np.isfinite(uv), -1)
    conf = np.where(sub.vis[a] & sub.vis[b], np.minimum(sub.conf[a], sub.conf[b]), sub.conf[near])
    conf = np.where(vis, conf, 0.0).astype(np.float32)
    return dataclasses.replace(sub, uv=uv.astype(np.float32), vis=vis, conf=conf)


PROBE_PX = 160  # long side of the motion probe's grey frames: motion at a quarter of a 640 px working image


def motion_px(frames: np.ndarray, work_size: int) -> np.ndarray:
    """(T,) how far the image moves from each frame's predecessor to it (0 for the first), in the
    tracker's working pixels (long side ``work_size``, never enlarged): the 99th percentile of the
    length of a coarse dense flow (DIS, ultrafast, long side :data:`PROBE_PX`), so a hand that
    fills a few percent of the view sets it, not the still background."""
    T = len(frames)
    out = np.zeros(T)
    if T < 2:
        return out
    h, w = frames.shape[1:3]
    s = min(1.0, PROBE_PX / max(h, w))
    size = (max(8, round(w * s)), max(8, round(h * s)))
    to_work = min(1.0, work_size / max(h, w)) / (size[0] / w)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
    prev = None
    for t, rgb in enumerate(frames):
        g = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA)
        if prev is not None:
            f = dis.calc(prev, g, None)
            out[t] = np.percentile(np.hypot(f[..., 0], f[..., 1]), 99) * to_work
        prev = g
    return out


def adaptive_frames(motion: np.ndarray, query_frames: np.ndarray, step_px: float, max_step: int) -> np.ndarray:
    """The clip indices to track (sorted) given each frame's motion ``motion`` (T,): frame t is
    skipped while the motion from the last tracked frame through frame t + 1 stays within
    ``step_px`` and the step within ``max_step`` frames; frame 0, the query frames and the last
    frame are always tracked."""
    T = len(motion)
    must = np.zeros(T, bool)
    must[np.asarray(query_frames, np.int64)] = True
    must[[0, T - 1]] = True
    out, last, acc = [0], 0, 0.0
    for t in range(1, T):
        acc += motion[t]
        if must[t] or t - last >= max_step or acc + motion[min(t + 1, T - 1)] > step_px:
            out.append(t)
            last, acc = t, 0.0
    return np.asarray(out, np.int64)


def frames_to_track(clip: Clip, query_frames: np.ndarray, cfg: TrackConfig) -> np.ndarray:
    """The clip indices the tracker sees: every ``max_fps`` when that is set (:func:`tracked_frames`),
    else where the image moves (:func:`adaptive_frames`), else every frame."""
    T = len(clip.frames)
    if cfg.max_fps > 0:
        return tracked_frames(T, clip.fps, cfg.max_fps, query_frames)
    if cfg.step_px <= 0 or cfg.max_step <= 1 or T < 3:
        return np.arange(T)
    return adaptive_frames(motion_px(clip.frames, cfg.work_size), query_frames, cfg.step_px, cfg.max_step)


def track_scheduled(tracker, clip: Clip, queries: np.ndarray, cfg: TrackConfig) -> Tracks:
    """``tracker.track(clip, queries)`` (queries (N, 3) rows ``(t, u, v)``, or (N, 2) points of
    frame 0), as the pipeline tracks: only the frames
    :func:`frames_to_track` picks tracked and the frames between filled in."""
    T = len(clip.frames)
    q = np.asarray(queries, np.float64)
    if q.ndim == 2 and q.shape[1] == 2:  # points of frame 0
        q = np.c_[np.zeros(len(q)), q]
    frames = frames_to_track(clip, np.unique(q[:, 0]).astype(np.int64), cfg)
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
        return track_scheduled(tracker, dataclasses.replace(clip, cache={}), stacked_queries(grid, query_frames),
                               cfg.track)
    Q = len(query_frames)
    uv = np.full((T, Q * n, 2), np.nan, np.float32)
    vis = np.zeros((T, Q * n), bool)
    conf = np.zeros((T, Q * n), np.float32)
    name = ""
    for a, b, qs in wins:
        part = sub_clip(clip, slice(a, b))
        tr = track_scheduled(tracker, part, stacked_queries(grid, [query_frames[i] - a for i in qs]), cfg.track)
        name = tr.tracker
        for k, i in enumerate(qs):
            f = query_frames[i]
            e = trace_end(f, b, cfg.chunk.horizon)
            cols, mine = slice(i * n, (i + 1) * n), slice(k * n, (k + 1) * n)
            uv[f:e, cols], vis[f:e, cols], conf[f:e, cols] = tr.uv[f - a:e - a, mine], tr.vis[f - a:e - a, mine], \
                tr.conf[f - a:e - a, mine]
    return Tracks(uv=uv, vis=vis, tracker=name, conf=conf)

