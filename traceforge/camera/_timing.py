"""When each pixel was seen: a rolling shutter's rows and a depth image's own time stamp.

A hand-held camera turning at 180 degrees a second moves 1.8 degrees in 10 ms. Two timing effects
of consumer RGB-D sensors are that large:

* **Rolling shutter.** The rows of one colour image are exposed one after another over the readout
  time ``tau``: row v is seen ``s_v = tau * (v / (H - 1) - 0.5)`` seconds after the middle row. A
  camera point seen at row v is ``exp([w] s_v) p_mid`` for angular velocity ``w`` (camera frame), so
  rotating an observed ray by ``-w s_v`` gives what a global-shutter camera at the middle row's time
  would have seen. (The translation during readout, millimetres, is ignored.)
* **Unsynchronised depth.** A depth image taken ``dt`` seconds after a colour ray was seen is seen
  from the pose ``exp([w] dt) cam + v dt``; its pixel for a colour pixel is found by mapping the
  colour ray through that motion (:func:`depth_at_colour`). With a rolling-shutter colour camera
  ``dt`` differs per row (the depth time minus the row's time).

The velocities come from the backend's own poses (finite differences over the frame times), so a
first pass without these corrections feeds a second pass with them.
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import geometry as geo


def frame_times(clip) -> tuple[np.ndarray, np.ndarray]:
    """(colour times, depth times) (T,) seconds; evenly at ``fps`` when the reader gives none."""
    T = clip.frames.shape[0]
    tc = clip.times if clip.times is not None else np.arange(T) / clip.fps
    td = clip.depth_times if clip.depth_times is not None else tc
    return np.asarray(tc, np.float64), np.asarray(td, np.float64)


def velocities(poses: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular (rad/s) and linear (m/s) velocity (T, 3) in each camera's frame, from ``cam_from_ref``
    poses by central differences (one-sided at the ends and next to frames without a pose; zero
    where neither neighbour has one)."""
    T = len(poses)
    w = np.zeros((T, 3))
    v = np.zeros((T, 3))
    ok = np.all(np.isfinite(poses.reshape(T, -1)), axis=1)
    for t in range(T):
        a = t - 1 if t > 0 and ok[t - 1] else t
        b = t + 1 if t < T - 1 and ok[t + 1] else t
        if a == b or not (ok[a] and ok[b]):
            continue
        d = poses[b] @ geo.invert(poses[a])  # cam_b_from_cam_a: left increments in the camera frame
        dt = times[b] - times[a]
        w[t] = geo.rotvec(d[:3, :3]) / dt
        v[t] = d[:3, 3] / dt
    return w, v


def row_offsets(v: np.ndarray, height: int, readout_s: float) -> np.ndarray:
    """Seconds after the middle row at which image rows ``v`` were exposed."""
    return readout_s * (np.asarray(v, np.float64) / max(height - 1, 1) - 0.5)


def unroll_points(p: np.ndarray, v: np.ndarray, w: np.ndarray, height: int, readout_s: float) -> np.ndarray:
    """Camera points (N, 3) observed at rows ``v`` -> where they are at the middle row's pose."""
    if readout_s == 0:
        return p
    s = row_offsets(v, height, readout_s)
    return geo.rotate(-w[None, :] * s[:, None], p)


def unroll_pixels(uv: np.ndarray, w: np.ndarray, K: np.ndarray, height: int, readout_s: float) -> np.ndarray:
    """Observed pixels (N, 2) -> the pixels a global-shutter camera at the middle row's time sees."""
    if readout_s == 0 or not np.any(w):
        return uv
    rays = geo.lift(uv.astype(np.float64), np.ones(len(uv)), K)
    return geo.project(unroll_points(rays, uv[:, 1], w, height, readout_s), K)[:, :2]


def depth_at_colour(depth: np.ndarray, uv: np.ndarray, K: np.ndarray, edge_tol: float,
                    w: np.ndarray | None = None, vel: np.ndarray | None = None, dt: np.ndarray | float = 0.0,
                    depth_readout_s: float = 0.0, iters: int = 3, unsure: np.ndarray | None = None
                    ) -> np.ndarray:
    """Depth along the colour camera's rays through pixels ``uv`` (N, 2), read from a depth image
    seen ``dt`` seconds (per point, or one value) after each ray, the camera moving at angular
    velocity ``w`` and velocity ``vel`` (camera frame); a rolling-shutter depth camera's row v'
    adds ``row_offsets(v')``. NaN where unknown, and where the (H, W) bool image ``unsure`` is set
    at the depth pixel read.

    Fixed point: guess the depth, map the colour point into the depth camera, read the depth image
    there, and take the colour depth that puts the point on that surface.
    """
    z = geo.sample_depth(depth, uv, edge_tol)
    at = uv
    moving = w is not None and (np.any(w) or np.any(vel)) and (np.any(dt) or depth_readout_s)
    if moving:
        H = depth.shape[0]
        ray = geo.lift(uv.astype(np.float64), np.ones(len(uv)), K)
        for _ in range(iters):
            d = np.broadcast_to(np.asarray(dt, np.float64), (len(uv),)) + row_offsets(
                np.nan_to_num(at[:, 1]), H, depth_readout_s)
            r = geo.rotate(w[None] * d[:, None], ray)  # the ray in the depth camera
            tr = vel[None] * d[:, None]
            at = geo.project(r * z[:, None] + tr, K)[:, :2]
            z = (geo.sample_depth(depth, at, edge_tol) - tr[:, 2]) / r[:, 2]
    if unsure is not None:
        H, W = unsure.shape
        ok = np.all(np.isfinite(at), axis=1)
        u = np.clip(np.rint(np.nan_to_num(at[:, 0])).astype(int), 0, W - 1)
        v = np.clip(np.rint(np.nan_to_num(at[:, 1])).astype(int), 0, H - 1)
        z = np.where(ok & ~unsure[v, u], z, np.nan)
    return z


def near_depth_edges(depth: np.ndarray, margin_px: int, tol: float) -> np.ndarray:
    """(H, W) bool: pixels within ``margin_px`` of a depth discontinuity (relative spread above
    ``tol``) or of a hole. Colour and depth are registered only to a few pixels (calibration, timing,
    rolling shutter), so depth read there may belong to the other surface."""
    k = np.ones((2 * margin_px + 1,) * 2, np.uint8)
    d = np.where(depth > 0, depth, 1e9).astype(np.float32)  # holes (0) count as a far surface
    return cv2.dilate(d, k) > cv2.erode(d, k) * np.float32(1 + tol)
