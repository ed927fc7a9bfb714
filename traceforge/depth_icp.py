"""Point-to-plane ICP between two depth images of one camera (projective association).

A geometric tool, not a pose backend: the sensor backend uses it only for a frame that its colour
tracks cannot register (motion blur), the ground-truth audit (``scripts/audit_tum_groundtruth.py``)
uses it as a depth-only second opinion on recorded poses, and the real-data tests use it to tell
whether a recording's ground truth agrees with its own depth.
Depth (H, W) is metres, 0 = unknown; poses are ``cam_t_from_cam_ref`` (4, 4), OpenCV axes.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import geometry as geo


def point_cloud_normals(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel points (H, W, 3) and unit normals (NaN where undefined) of a depth image."""
    H, W = depth.shape
    vv, uu = np.mgrid[0:H, 0:W]
    z = np.where(depth > 0.1, depth, np.nan).astype(np.float64)
    P = geo.lift(np.stack([uu, vv], -1).reshape(-1, 2).astype(np.float64), z.reshape(-1), K).reshape(H, W, 3)
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    return P, n / np.linalg.norm(n, axis=-1, keepdims=True)


def icp_step(depth_prev: np.ndarray, depth_t: np.ndarray, K: np.ndarray, init: np.ndarray | None = None,
             iters: int = 20, max_dist: float = 0.03, step: int = 2) -> tuple[np.ndarray, float, float]:
    """``cam_t_from_cam_prev`` (4, 4) by point-to-plane ICP of ``depth_t`` against ``depth_prev``,
    started from ``init`` (no motion by default), and the median point-to-plane residual (metres)
    at the start and at the end."""
    H, W = depth_prev.shape
    P, n = point_cloud_normals(depth_prev, K)
    vv, uu = np.mgrid[0:H:step, 0:W:step]
    z = depth_t[::step, ::step].astype(np.float64)
    m = z > 0.1
    pts = geo.lift(np.stack([uu, vv], -1)[m].astype(np.float64), z[m], K)

    def matches(prev_from_t):
        q = geo.transform(prev_from_t, pts)
        uvz = geo.project(q, K)
        u, v = np.round(uvz[:, 0]), np.round(uvz[:, 1])
        ok = np.isfinite(u) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        q, u, v = q[ok], u[ok].astype(int), v[ok].astype(int)
        nr = n[v, u]
        r = np.einsum("ij,ij->i", q - P[v, u], nr)
        use = np.isfinite(r) & (np.abs(r) < max_dist)
        return q[use], nr[use], r[use]

    prev_from_t = np.eye(4) if init is None else geo.invert(init)
    q, nr, r = matches(prev_from_t)
    start = float(np.median(np.abs(r)))
    for _ in range(iters):
        # Linearised: r + n.(w x q) + n.dt = 0 for a small update (w, dt) applied after prev_from_t.
        x = np.linalg.lstsq(np.hstack([np.cross(q, nr), nr]), -r, rcond=None)[0]
        prev_from_t = geo.se3(cv2.Rodrigues(x[:3])[0], x[3:]) @ prev_from_t
        q, nr, r = matches(prev_from_t)
    return geo.invert(prev_from_t), start, float(np.median(np.abs(r)))


def depth_residual(depth_ref, depth_t, K, t_from_ref, step: int = 2) -> float:
    """Median point-to-plane distance (metres) of frame t's depth mapped into the reference's (every
    ``step``-th pixel of frame t)."""
    return icp_step(depth_ref, depth_t, K, init=t_from_ref, iters=0, step=step)[2]
