"""One triplet from its query's tracks and cameras: lift, retime, metadata (stage)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .config import VERSION, Config
from .lift import image_space, point_depth, to_reference
from .retime import retime
from .triplets import pose_missing
from .types import Cameras, Clip, SourceInfo, Tracks, TripletResult


def lift_stage(tracks: Tracks, cams: Cameras, cfg: Config) -> tuple[str, np.ndarray, np.ndarray, str | None, dict]:
    """(mode, uvz (T, N, 3), valid (T, N), reason, quality): 3D in the reference camera when the
    cameras are reliable and the reference frame has a pose and enough depth, else the honest 2D trace."""
    c = cfg.camera
    if cams.ok and pose_missing(cams):
        uvz, valid = image_space(tracks)
        return "2d", uvz, valid, "no camera pose for this triplet's reference frame", {}
    if cams.ok:
        z = point_depth(tracks, cams, c.depth_edge_tol, c.depth_min, c.depth_max, c.depth_continuity_px,
                        c.depth_continuity_tol)
        fill = float(np.isfinite(z[0]).mean())
        if fill >= c.min_depth_fill:
            uvz, valid = to_reference(tracks, z, cams)
            return "3d", uvz, valid, None, {"depth_fill_ref": fill}
        reason = f"only {fill:.0%} of grid points have depth in the reference frame (needs {c.min_depth_fill:.0%})"
        uvz, valid = image_space(tracks)
        return "2d", uvz, valid, reason, {"depth_fill_ref": fill}
    uvz, valid = image_space(tracks)
    return "2d", uvz, valid, cams.reason, {}


def raw_arrays(clip: Clip, t0: int, tracks: Tracks, uvz: np.ndarray, poses: np.ndarray) -> dict[str, np.ndarray]:
    """``raw.npz``: frames, every per-point array of the tracks (uv, vis, and any added later), uvz_ref,
    cam_from_ref (relative to the triplet's reference frame)."""
    T, N = tracks.vis.shape
    raw: dict[str, np.ndarray] = {"frames": clip.indices[t0:t0 + T].astype(np.int64)}
    for name, v in vars(tracks).items():
        if isinstance(v, np.ndarray) and v.shape[:2] == (T, N):
            raw[name] = v.astype(np.float32) if v.dtype.kind == "f" else v
    raw["uvz_ref"] = uvz.astype(np.float32)
    raw["cam_from_ref"] = poses.astype(np.float64)
    return raw


def make_triplet(clip: Clip, info: SourceInfo, cfg: Config, q: int, t0: int, tracks: Tracks, cams: Cameras
                 ) -> TripletResult:
    """Query q (clip frame t0) of ``clip``: its lifted, retimed trace and metadata. ``tracks`` and
    ``cams`` are already cut to the query (:mod:`traceforge.triplets`)."""
    mode, uvz, valid, reason, lq = lift_stage(tracks, cams, cfg)
    K = cams.K if mode == "3d" else info.K
    trace, tvalid, rinfo = retime(uvz, valid, cfg.retime, K, clip.size, metric_3d=(mode == "3d"))
    quality = {**cams.quality, **lq, "visible_frac": float(tracks.vis.mean()), "valid_frac": float(tvalid.mean())}
    ref_depth = src = None
    if mode == "3d" and cams.depth is not None and np.any(cams.depth[0] > 0):
        ref_depth, src = cams.depth[0], cams.depth_source  # the backend's map of frame f
    elif clip.depth is not None:
        ref_depth, src = clip.depth[t0], info.depth_source  # the recording's
    n = len(tracks.vis)
    poses = cams.cam_from_ref if mode == "3d" else np.full((n, 4, 4), np.nan)
    depth_meta = None
    if ref_depth is not None:
        depth_meta = {"source": src, "unit": "mm"}
        if info.extra.get("depth_registered"):  # mapped from its own camera (traceforge.io.register)
            depth_meta["registered_from"] = {k: info.extra[k] for k in ("depth_K", "color_from_depth")}
    ch = clip.chunk
    f = int(clip.indices[t0])
    W, H = clip.size
    meta: dict[str, Any] = {
        "source": str(info.path),
        "chunk": int(ch.index),
        "query": int(q),
        "frames": [f, int(clip.indices[t0 + n - 1]) + 1],  # to the chunk's end, or the horizon
        "ref_frame": f,
        "chunk_frames": [int(ch.start), int(ch.end)],
        "fps": float(clip.fps),
        "image_size": [W, H],
        "K": None if K is None else np.asarray(K).tolist(),
        "mode": mode,
        "scale": cams.scale if mode == "3d" else None,
        "depth": depth_meta,
        "pose": {"source": cams.pose_source if mode == "3d" else None},
        "tracker": tracks.tracker,
        "grid": [cfg.track.grid, cfg.track.grid],
        "steps": cfg.retime.steps,
        "retime": rinfo,
        "quality": quality,
        "reason": reason,
        "chunk_origin": ch.origin,
        "version": VERSION,
    }
    return TripletResult(chunk=ch, query=q, ref_frame=f, mode=mode, trace=trace, valid=tvalid,
                         raw=raw_arrays(clip, t0, tracks, uvz, poses), ref_rgb=clip.frames[t0],
                         ref_depth=ref_depth, K=K, meta=meta)
