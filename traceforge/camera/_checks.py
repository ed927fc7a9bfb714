"""Checks that a COLMAP-backend reconstruction is right before it is called 3D (issue 33).

The structure from motion's own gates (registered fraction, bundle-adjustment residual, parallax) pass
reconstructions that are self-consistent but wrong: on fast turns a rotation error can trade against
a translation error and still fit the tracks, and a depth map can be confidently wrong. These checks
compare the result with evidence it was not fitted to:

* **rotation against the image motion** (:func:`rotation_disagreement`): between consecutive posed
  frames, a homography fitted to the grid tracks (RANSAC) is a rotation-only model of the motion; its
  rotation may differ from the camera's only by the angle the camera's step subtends at the scene (the
  part of the image motion a translation makes); an essential matrix is the model with translation.
  When neither agrees with the camera's rotation, the images contradict the pose. One pair is noisy
  (a plane can dominate the homography, a tiny step destabilises the essential matrix), so the
  backend gates the 90th percentile over the chunk's frame steps.
* **each query frame's own registration** (:func:`frame_reprojection`): the static grid points'
  reference 3D reprojected into that frame, against where they were tracked.
* **its depth map against the sparse points** (:func:`depth_vs_points`): the plane sweep and the
  triangulated points are two estimates of the same surfaces; they must agree.

Before any of it, :func:`at_rest` tells a camera at rest from the grid tracks alone: such a chunk
has no parallax, and structure from motion is not run only to find that out.

:func:`check_query_depth` and :func:`check_query_poses` turn the per-query figures into reasons a
person can read (``c``: the ColmapConfig, ``pc``: the CameraConfig with the gates).
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import geometry as geo


def rotation_disagreement(uv: np.ndarray, vis: np.ndarray, poses: np.ndarray, good: np.ndarray, K: np.ndarray,
                          z_med: np.ndarray, ransac_px: float, min_points: int = 20,
                          max_points: int = 1600) -> np.ndarray:
    """Per frame t (T,): degrees by which the camera's rotation from t-1 to t disagrees with the image
    motion between the two frames' tracks ``uv`` (T, N, 2), as the better of two explanations of it:
    a rotation only (homography), allowed the angle the camera's step subtends at ``z_med[t-1]`` (the
    scene's median depth in frame t-1), or a general motion (essential matrix, whose rotation a
    translation does not bias, but which a tiny step can make unstable). NaN where not measured (a
    frame or its predecessor without pose, too few shared tracks). At most ``max_points`` tracks a pair,
    an even subset (many query grids: the two RANSAC fits would cost more than the rest)."""
    T = len(poses)
    out = np.full(T, np.nan)
    Kinv = np.linalg.inv(K)
    for t in range(1, T):
        if not (good[t] and good[t - 1]):
            continue
        m = vis[t] & vis[t - 1] & np.all(np.isfinite(uv[t]), -1) & np.all(np.isfinite(uv[t - 1]), -1)
        idx = np.flatnonzero(m)
        if len(idx) < min_points:
            continue
        if len(idx) > max_points:
            idx = idx[np.linspace(0, len(idx) - 1, max_points).round().astype(int)]
        a, b = uv[t - 1, idx].astype(np.float64), uv[t, idx].astype(np.float64)
        H, _ = cv2.findHomography(a, b, cv2.RANSAC, ransac_px)
        if H is None:
            continue
        U, _, Vt = np.linalg.svd(Kinv @ H @ K)  # the nearest rotation (H is known up to scale)
        Rh = U @ Vt * np.sign(np.linalg.det(U @ Vt))
        step = poses[t] @ geo.invert(poses[t - 1])
        allow = np.degrees(np.arctan2(np.linalg.norm(step[:3, 3]), z_med[t - 1]))
        out[t] = geo.rotation_angle_deg(step[:3, :3] @ Rh.T) - allow
        E, em = cv2.findEssentialMat(a, b, K, cv2.RANSAC, 0.999, ransac_px)
        if E is not None and E.shape == (3, 3):
            _, Re, _, _ = cv2.recoverPose(E, a, b, K, mask=em.copy())
            out[t] = min(out[t], geo.rotation_angle_deg(step[:3, :3] @ Re.T))
    return out


def frame_reprojection(uv: np.ndarray, vis: np.ndarray, pose: np.ndarray, K: np.ndarray, X: np.ndarray,
                       use: np.ndarray) -> tuple[float, int]:
    """(median pixel error, points) of the points ``X`` (N, 3, reference frame) flagged ``use`` and seen
    in this frame (``uv``/``vis`` (N, ...)) under its ``pose`` (cam_from_ref)."""
    m = use & vis & np.isfinite(X[:, 0]) & np.all(np.isfinite(uv), -1)
    if not m.any():
        return float("inf"), 0
    p = geo.transform(pose, X[m])
    front = p[:, 2] > 0
    if not front.any():
        return float("inf"), 0
    err = np.linalg.norm(geo.project(p[front], K)[:, :2] - uv[m][front], axis=1)
    return float(np.median(err)), int(front.sum())


def depth_vs_points(depth: np.ndarray, pose: np.ndarray, K: np.ndarray, pts: np.ndarray,
                    edge_tol: float = 0.05) -> tuple[float, int]:
    """(median relative difference, points compared) between a frame's dense depth and the sparse
    points ``pts`` (reference frame) seen in front of it and inside it."""
    p = geo.transform(pose, pts)
    p = p[p[:, 2] > 0]
    if not len(p):
        return float("nan"), 0
    uvz = geo.project(p, K)
    zd = geo.sample_depth(depth, uvz[:, :2], edge_tol)
    ok = np.isfinite(zd) & (zd > 0)
    if not ok.any():
        return float("nan"), 0
    return float(np.median(np.abs(zd[ok] - uvz[ok, 2]) / uvz[ok, 2])), int(ok.sum())


def median_depth(pose: np.ndarray, pts: np.ndarray) -> float:
    """Median depth of the points ``pts`` (reference frame) in front of the camera ``pose``; NaN if none."""
    z = geo.transform(pose, pts)[:, 2]
    return float(np.median(z[z > 0])) if (z > 0).any() else np.nan


def check_query_depth(clip, poses, depth, pts, K, c, pc, q: dict) -> dict:
    """Reasons (keyed by the query frame's clip index, as text: JSON) why a query frame's triplet is 2D
    although the chunk's cameras pass: its depth map disagrees with the sparse points. A map that too
    few points fall on is cleared instead (``depth`` is changed in place). Records
    ``query_depth_vs_points`` and ``query_depth_unchecked`` in ``q``."""
    why, dvp, dropped = {}, {}, []
    for t in clip.queries:
        if not np.all(np.isfinite(poses[t])):
            continue  # the triplet says "no camera pose" itself
        d, nd = depth_vs_points(depth[t], poses[t], K, pts)
        dvp[str(t)] = round(d, 4)
        f = clip.chunk.start + t
        if nd < c.min_pnp_points:
            # Too few points to check it against (often no map at all: no posed neighbour with parallax).
            # The triplet's traces have their own triangulated depth; an unchecked map is not used.
            if (depth[t] > 0).any():
                depth[t] = 0
                dropped.append(f)
        elif not d <= pc.max_depth_vs_points:
            why[str(t)] = (f"frame {f}'s depth map disagrees with the triangulated points (median "
                           f"{d:.1%} over {nd} points; needs <= {pc.max_depth_vs_points:.0%})")
    q["query_depth_vs_points"] = dvp
    if dropped:
        q["query_depth_unchecked"] = dropped
    return why


def check_query_poses(clip, tracks, poses, K, cls: dict, c, q: dict) -> dict:
    """Reasons, as :func:`check_query_depth`, why a query frame's own registration is not good enough:
    the static grid points reprojected into it, against their tracks. Records ``query_reproj_px``."""
    why, rep = {}, {}
    for t in clip.queries:
        if not np.all(np.isfinite(poses[t])):
            continue
        err, n = frame_reprojection(tracks.uv[t].astype(np.float64), tracks.vis[t], poses[t], K, cls["X_ref"],
                                    cls["static"])
        rep[str(t)] = round(err, 3)
        if n < c.min_pnp_points or err > c.max_frame_reproj_px:
            why[str(t)] = (f"frame {clip.chunk.start + t}'s camera pose is not supported by its own image: the "
                           f"static points reproject {err:.2f} px off their tracks ({n} points; needs <= "
                           f"{c.max_frame_reproj_px} px)")
    q["query_reproj_px"] = rep
    return why


REST_PX = 1.0  # source pixels: a static point of a camera at rest moves less than this, start to end
REST_FRAC = 0.5  # ... and at least this share of the first grid's points, seen throughout, do so
REST_POINTS = 50  # ... of at least this many


def at_rest(clip, tracks) -> float | None:
    """The share of the chunk's first query grid's points, seen in every frame from their query frame
    on, that never move more than :data:`REST_PX` from where they start, when that share shows a
    camera at rest (at least :data:`REST_FRAC` of :data:`REST_POINTS` or more); else None. A camera at
    rest has no parallax to recover depth from: structure from motion's feature tracking over the
    chunk was the camera stage's whole time on the static-camera clips (03_blocks.mp4 1.7 s, 3
    chunks), only to find no parallax. A camera that moves, even a little, moves its static points
    by more than a pixel somewhere in the chunk (a translation that gives parallax moves them by
    many)."""
    q0 = int(min(clip.queries)) if clip.queries else 0
    cols = np.flatnonzero(tracks.vis[q0])  # the first grid's points: later grids start later
    seen = tracks.vis[q0:, cols].all(axis=0)
    if seen.sum() < REST_POINTS:
        return None
    uv = tracks.uv[q0:, cols[seen]]
    moved = np.linalg.norm(uv - uv[:1], axis=-1).max(axis=0)
    frac = float((moved < REST_PX).mean())
    return frac if frac >= REST_FRAC else None
