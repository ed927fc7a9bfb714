"""Lift tracked pixels to 3D and express them in the reference camera (stage)."""

from __future__ import annotations

import numpy as np

from . import geometry as geo
from .types import Cameras, Tracks


def point_depth(tracks: Tracks, cams: Cameras, edge_tol: float, zmin: float, zmax: float) -> np.ndarray:
    """Depth ``Z_t(u, v)`` at every tracked point, (T, N); NaN where unknown or not visible."""
    if cams.point_depth is not None:
        z = cams.point_depth.astype(np.float64).copy()
    else:
        z = np.stack([geo.sample_depth(d, uv, edge_tol) for d, uv in zip(cams.depth, tracks.uv)])
    z[~tracks.vis | ~np.isfinite(z) | (z < zmin) | (z > zmax)] = np.nan
    return z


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
