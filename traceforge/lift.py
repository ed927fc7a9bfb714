"""Lift tracked pixels to 3D and express them in the reference camera (stage)."""

from __future__ import annotations

import numpy as np

from . import geometry as geo
from .types import Cameras, Tracks


def point_depth(tracks: Tracks, cams: Cameras, edge_tol: float, zmin: float, zmax: float,
                continuity_px: int = 0, continuity_tol: float = 0.0) -> np.ndarray:
    """Depth ``Z_t(u, v)`` at every tracked point, (T, N); NaN where unknown or not visible.

    With ``continuity_tol`` > 0, a depth reading that jumps away from where the point's last lifted
    position says it should be (more than ``continuity_tol``, relative) is not trusted: a track a
    pixel or two off near a depth edge reads the surface behind it. The point then takes the depth
    within ``continuity_px`` pixels that continues it, where the backend's depth map is read at
    the track (no ``point_depth`` of its own), else no depth in that frame. After
    :data:`MAX_DEPTH_SKIPS` frames in a row, the new depth is taken: the point really moved.
    """
    if cams.point_depth is not None:
        z = cams.point_depth.astype(np.float64).copy()
        r = 0  # the backend reads depth along its own rays (timing, rolling shutter): keep to them
    else:
        z = np.stack([geo.sample_depth(d, uv, edge_tol) for d, uv in zip(cams.depth, tracks.uv)])
        r = continuity_px
    z[~tracks.vis | ~np.isfinite(z) | (z < zmin) | (z > zmax)] = np.nan
    if continuity_tol > 0:
        z = _continue_depth(z, tracks, cams, r, continuity_tol, zmin, zmax)
    return z


MAX_DEPTH_SKIPS = 2  # fr1_rpy stillness p90 max: 9.5% (5 frames: 9.1%, never: 8.0%, no check: 11.4%)


def _continue_depth(z: np.ndarray, tracks: Tracks, cams: Cameras, r: int, tol: float, zmin: float,
                    zmax: float) -> np.ndarray:
    T, N = z.shape
    o = np.arange(-r, r + 1)
    du, dv = (x.ravel() for x in np.meshgrid(o, o))
    last = np.full((N, 3), np.nan)  # each point's last lifted position, reference camera
    skips = np.zeros(N, np.int64)
    out = z.copy()
    for t in range(T):
        pose = cams.cam_from_ref[t]
        if not np.all(np.isfinite(pose)):
            continue
        uv = tracks.uv[t].astype(np.float64)
        expect = geo.transform(pose, last)[:, 2]  # where each point's depth should be now
        with np.errstate(invalid="ignore"):
            jump = np.isfinite(out[t]) & np.isfinite(expect) & ~(np.abs(out[t] - expect) <= tol * expect)
        if jump.any() and r > 0:
            H, W = cams.depth.shape[1:]
            j = np.flatnonzero(jump)
            ui = np.clip(np.rint(uv[j, 0]).astype(int)[:, None] + du, 0, W - 1)
            vi = np.clip(np.rint(uv[j, 1]).astype(int)[:, None] + dv, 0, H - 1)
            cand = cams.depth[t][vi, ui].astype(np.float64)
            gap = np.where((cand >= zmin) & (cand <= zmax), np.abs(cand - expect[j, None]), np.inf)
            best = gap.argmin(axis=1)
            good = gap[np.arange(len(j)), best] <= tol * expect[j]
            out[t, j[good]] = cand[np.arange(len(j)), best][good]
            jump[j[good]] = False
        drop = jump & (skips < MAX_DEPTH_SKIPS)
        out[t, drop] = np.nan
        skips = np.where(drop, skips + 1, 0)
        have = np.isfinite(out[t])
        if have.any():
            last[have] = geo.transform(geo.invert(pose), geo.lift(uv[have], out[t, have], cams.K))
    return out


def to_reference(tracks: Tracks, z: np.ndarray, cams: Cameras) -> tuple[np.ndarray, np.ndarray]:
    """(u, v, Z) of each tracked point in the reference camera, (T, N, 3), and validity (T, N).

    ``[X, Y, Z] = Z K^-1 [u, v, 1]`` in frame t, then ``p_ref = ref_from_cam_t p``, then projected with
    K into the reference image. A frame without a pose (NaN) gives invalid points.
    """
    K = cams.K
    p_cam = geo.lift(tracks.uv.astype(np.float64), z, K)
    if cams.row_rotvec is not None:  # rolling shutter: each row's point at its frame's middle-row pose
        H = cams.depth.shape[1]
        f = 2.0 * (tracks.uv[..., 1].astype(np.float64) / max(H - 1, 1) - 0.5)
        p_cam = geo.rotate(-cams.row_rotvec[:, None, :] * f[..., None], p_cam)
    ref_from_cam = geo.invert(np.nan_to_num(cams.cam_from_ref, nan=0.0))
    p_ref = geo.transform(ref_from_cam[:, None], p_cam)
    uvz = geo.project(p_ref, K)
    pose_ok = np.all(np.isfinite(cams.cam_from_ref.reshape(len(z), -1)), axis=1)
    valid = tracks.vis & np.isfinite(z) & pose_ok[:, None] & np.all(np.isfinite(uvz), axis=-1)
    uvz[~valid] = np.nan
    return uvz.astype(np.float32), valid


def image_space(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """The 2D-only trace: tracked (u, v) in each frame's own pixels, Z = NaN."""
    T, N = tracks.vis.shape
    uvz = np.full((T, N, 3), np.nan, dtype=np.float32)
    uvz[..., :2] = np.where(tracks.vis[..., None], tracks.uv, np.nan)
    return uvz, tracks.vis.copy()
