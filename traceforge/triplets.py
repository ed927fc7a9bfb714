"""Query frames and the triplets of one chunk (stage).

A chunk ``[s, e)`` has query frames ``f = s, s + stride, ...`` (``chunk.query_stride``; 0 = only s),
each kept while ``e - f >= chunk.query_min_frames`` (s is always kept). The grids of all query frames
are tracked in one tracker call, as ``(t, u, v)`` queries stacked query by query, and the chunk's
depth and poses are estimated once; this module then cuts out what belongs to query f:

* its tracks: frames ``[f, e)``, its own 400 columns (every per-point array of :class:`Tracks`, so a
  field added there, e.g. a confidence, travels along);
* its cameras: ``cam_from_f[t] = cam_from_ref[t] @ inv(cam_from_ref[f])``, in the chunk's one scale,
  so every triplet of a chunk is metric, or relative with the same scale;
* its depth: frame f's map (and the backend's per-point depths, where it gives them).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import geometry as geo
from .config import ChunkConfig, Config
from .types import Cameras, Chunk, Tracks


def query_frames(chunk: Chunk, cc: ChunkConfig) -> list[int]:
    """The chunk's query frames, as source indices (sorted; the first is ``chunk.start``)."""
    s, e = chunk.start, chunk.end
    if cc.query_stride < 0:
        raise ValueError(f"chunk.query_stride must be >= 0 (0 = one triplet per chunk), got {cc.query_stride}")
    if cc.query_stride == 0:
        return [s]
    return [s] + [f for f in range(s + cc.query_stride, e, cc.query_stride) if e - f >= cc.query_min_frames]


def trace_end(f: int, T: int, horizon: int) -> int:
    """The end (exclusive, clip index) of query frame f's trace in a clip of T frames: the clip's end,
    or ``chunk.horizon`` frames after f (0: no horizon)."""
    return T if horizon <= 0 else min(T, f + horizon)


def stacked_queries(grid: np.ndarray, local_frames: list[int]) -> np.ndarray:
    """(Q * N, 3) rows ``(t, u, v)``: the grid at each query frame t (clip index), query after query."""
    return np.concatenate([np.column_stack([np.full(len(grid), t, np.float64), grid]) for t in local_frames])


def slice_tracks(tracks: Tracks, q: int, n: int, t0: int, t1: int | None = None) -> Tracks:
    """Query q's tracks: frames ``t0..t1`` (default: to the end) and columns ``q*n .. (q+1)*n`` of
    every (T, N, ...) array."""
    T, N = tracks.vis.shape
    cols = slice(q * n, (q + 1) * n)
    cut = {}
    for f in dataclasses.fields(tracks):
        v = getattr(tracks, f.name)
        if isinstance(v, np.ndarray) and v.shape[:2] == (T, N):
            cut[f.name] = v[t0:t1, cols]
    return dataclasses.replace(tracks, **cut)  # keeps the class and every other field


def rebase_cameras(cams: Cameras, t0: int) -> np.ndarray:
    """``cam_from_f`` (T - t0, 4, 4) for the frames from t0 on; NaN throughout when frame t0 has no pose."""
    poses = cams.cam_from_ref[t0:]
    base = cams.cam_from_ref[t0]
    if not np.all(np.isfinite(base)):
        return np.full_like(poses, np.nan)
    out = poses @ geo.invert(base)
    out[0] = np.eye(4)  # exact (the product is identity up to rounding)
    return out


def slice_cameras(cams: Cameras, q: int, n: int, t0: int, t1: int | None = None) -> Cameras:
    """The chunk's cameras as seen from query q's frame t0, frames ``t0..t1`` (default: to the
    end; same K, scale and sources)."""
    if not cams.ok:
        return cams
    why = cams.quality.get("query_2d", {}).get(str(t0))  # the backend's verdict on this query frame alone
    if why:
        return dataclasses.replace(cams, ok=False, reason=why)
    pd = None if cams.point_depth is None else cams.point_depth[t0:t1, q * n:(q + 1) * n]
    depth = None if cams.depth is None else cams.depth[t0:t1]
    rs = None if cams.row_rotvec is None else cams.row_rotvec[t0:t1]  # per frame, in that frame's own camera
    return dataclasses.replace(cams, cam_from_ref=rebase_cameras(cams, t0)[:None if t1 is None else t1 - t0],
                               depth=depth, point_depth=pd, row_rotvec=rs)


def pose_missing(cams: Cameras) -> bool:
    """True when the (rebased) cameras have no pose for their own reference frame."""
    return cams.ok and not np.all(np.isfinite(cams.cam_from_ref[0]))


def triplet_key(video_id: str, k: int, f: int) -> str:
    """The storage contract's key of chunk k's triplet with reference frame f (source index)."""
    return f"{video_id}-{k:04d}-{f:06d}"


def local_frames(chunk: Chunk, cfg: Config) -> list[int]:
    """Query frames as clip indices (0 = the chunk's start)."""
    return [f - chunk.start for f in query_frames(chunk, cfg.chunk)]
