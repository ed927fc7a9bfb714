"""Camera geometry: the one place that owns TraceForge's conventions.

* Pixels: ``(u, v)`` with u to the right and v down; the centre of the top-left pixel is ``(0, 0)``.
* Cameras: OpenCV axes (x right, y down, z forward); ``K`` is the 3x3 pinhole matrix.
* Depth ``Z`` is metres (or the relative unit of a monocular reconstruction) along the optical axis.
* Poses are 4x4 ``a_from_b`` matrices mapping homogeneous points of frame b to frame a:
  ``cam_from_ref @ [p_ref, 1] = [p_cam, 1]``. The reference camera of a chunk is its world frame.
* Lifting: ``[X, Y, Z] = Z * K^-1 [u, v, 1]``; into the reference camera ``p_ref = ref_from_cam @ p``,
  which is ``R_ref (p_w - t_ref)`` when the poses are camera centres ``t`` and rotations in a world.
"""

from __future__ import annotations

import numpy as np


def grid_points(width: int, height: int, n: int = 20) -> np.ndarray:
    """The keypoint grid, ``(n*n, 2)`` float32 pixels.

    ``u = linspace(W/n, W - W/n, n)``, same for v, row-major: point ``k = row * n + col``.
    """
    us = np.linspace(width / n, width - width / n, n)
    vs = np.linspace(height / n, height - height / n, n)
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float32)


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def lift(uv: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project pixels ``uv`` (..., 2) with depth ``z`` (...) to camera points (..., 3)."""
    x = (uv[..., 0] - K[0, 2]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * z, y * z, z], axis=-1)


def project(p: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project camera points (..., 3) to ``(u, v, Z)`` (..., 3); u, v are NaN where Z <= 0."""
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = np.where(z > 0, z, np.nan)
        u = K[0, 0] * p[..., 0] / zs + K[0, 2]
        v = K[1, 1] * p[..., 1] / zs + K[1, 2]
    return np.stack([u, v, z], axis=-1)


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply 4x4 ``T`` (or a stack (..., 4, 4) broadcast against p) to points (..., 3)."""
    T = np.asarray(T)
    if T.ndim == 2:  # one map: column by column, for 300k points 7 ms against 25 ms (einsum), 80 ms (matmul)
        R, t = T[:3, :3], T[:3, 3]
        return p[..., 0, None] * R[:, 0] + p[..., 1, None] * R[:, 1] + p[..., 2, None] * R[:, 2] + t
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (..., 3, 3) in degrees."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def pose_errors(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (degrees) and translation (same unit as the poses) errors of ``cam_from_ref`` stacks."""
    d = est @ invert(gt)
    return rotation_angle_deg(d[..., :3, :3]), np.linalg.norm(
        camera_centres(est) - camera_centres(gt), axis=-1
    )


def camera_centres(cam_from_world: np.ndarray) -> np.ndarray:
    """Camera centres in the world frame, (..., 3)."""
    return invert(cam_from_world)[..., :3, 3]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions ``qx qy qz qw`` (..., 4) -> rotation matrices (..., 3, 3) (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions ``qx qy qz qw`` (..., 4) with ``qw >= 0``.

    Each rotation uses the best-conditioned of the four closed forms (the largest of |w|, |x|, |y|,
    |z|), so no branch divides by a small number.
    """
    m = np.asarray(R, np.float64).reshape(np.shape(R)[:-2] + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = np.moveaxis(m, -1, 0)
    q_abs = np.sqrt(np.maximum(0.0, np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                                              1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)))
    cand = np.stack([  # rows: the quaternion (w, x, y, z) scaled by 2 q_abs[k], from branch k
        np.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], -1),
        np.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], -1),
        np.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], -1),
    ], -2) / (2.0 * np.maximum(q_abs[..., None], 0.1))
    best = np.take_along_axis(cand, q_abs.argmax(-1)[..., None, None], axis=-2)[..., 0, :]
    out = best[..., [1, 2, 3, 0]]
    out = out / np.linalg.norm(out, axis=-1, keepdims=True)
    return np.where(out[..., 3:4] < 0, -out, out)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s R src + t`` from corresponding points (N, 3); returns (s, R, t)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var) if with_scale and var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def sample_depth(depth: np.ndarray, uv: np.ndarray, edge_tol: float = 0.05) -> np.ndarray:
    """Depth at sub-pixel positions ``uv`` (N, 2) of a (H, W) map; NaN where unknown.

    Bilinear where the four neighbours agree within ``edge_tol`` (relative), else the nearest pixel,
    so a point on a depth edge takes one side's depth instead of a blend that lies on neither surface.
    """
    H, W = depth.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u <= W - 1) & (v <= H - 1)
    out = np.full(len(uv), np.nan, dtype=np.float64)
    if not inside.any():
        return out
    ui, vi = u[inside], v[inside]
    u0 = np.clip(np.floor(ui).astype(int), 0, W - 2 if W > 1 else 0)
    v0 = np.clip(np.floor(vi).astype(int), 0, H - 2 if H > 1 else 0)
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    du, dv = ui - u0, vi - v0
    d00, d01 = depth[v0, u0], depth[v0, u1]
    d10, d11 = depth[v1, u0], depth[v1, u1]
    quad = np.stack([d00, d01, d10, d11]).astype(np.float64)
    good = np.all(np.isfinite(quad) & (quad > 0), axis=0)
    lo, hi = quad.min(0), quad.max(0)
    smooth = good & (hi <= lo * (1 + edge_tol))
    bil = (d00 * (1 - du) * (1 - dv) + d01 * du * (1 - dv) + d10 * (1 - du) * dv + d11 * du * dv)
    near = depth[np.rint(vi).astype(int), np.rint(ui).astype(int)].astype(np.float64)
    near = np.where(np.isfinite(near) & (near > 0), near, np.nan)
    out[inside] = np.where(smooth, bil, near)
    return out


def rotate(rotvec: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotate points ``p`` (..., 3) each by its own rotation vector ``rotvec`` (..., 3) (Rodrigues)."""
    th = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    k = np.divide(rotvec, th, out=np.zeros_like(rotvec, dtype=np.float64), where=th > 0)
    c, s = np.cos(th), np.sin(th)
    return p * c + np.cross(k, p) * s + k * np.sum(k * p, axis=-1, keepdims=True) * (1 - c)


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3) (angles below 180 degrees)."""
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    scale = np.where(s > 1e-9, th / (2 * np.where(s > 1e-9, s, 1.0)), 0.5)
    return w * scale[..., None]


def rotation_from_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of one rotation vector (3,)."""
    return np.stack([rotate(np.asarray(r, np.float64), e) for e in np.eye(3)], axis=1)


def pnp_refined(obj: np.ndarray, img: np.ndarray, K: np.ndarray, thr: float, min_inliers: int, *,
                iters: int = 100, confidence: float = 0.999, rounds: int = 2, init: np.ndarray | None = None,
                init_frac: float = 0.6) -> tuple[np.ndarray | None, np.ndarray, float]:
    """``cam_from_world`` (4, 4) from world points ``obj`` (M, 3) seen at pixels ``img`` (M, 2).

    RANSAC (SQPnP) finds the inliers; then, ``rounds`` times, Levenberg-Marquardt refines on them and
    the inliers are re-collected with the refined pose (reprojection < ``thr`` px), because RANSAC's
    minimal-sample pose misjudges the points near the threshold. With ``init`` (a 3x4 or 4x4 pose, e.g.
    the previous frame's) an iterative solve from it is tried first and kept when at least
    ``init_frac`` of the points fit it; RANSAC runs only when it does not. Returns
    (pose or None, inlier indices, median inlier reprojection error px; inf on failure).
    """
    import cv2  # geometry itself stays importable without OpenCV

    fail = np.inf
    if len(obj) < max(6, min_inliers):
        return None, np.zeros(0, int), fail
    obj = np.ascontiguousarray(obj, np.float64)
    img = np.ascontiguousarray(img, np.float64)

    def inliers(rv, tv):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, None)
        err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
        return np.flatnonzero(err < thr), err

    found = None
    if init is not None:
        rv0, _ = cv2.Rodrigues(np.asarray(init[:3, :3], np.float64))
        ok, rv, tv = cv2.solvePnP(obj, img, K, None, rv0, np.asarray(init[:3, 3], np.float64).reshape(3, 1).copy(),
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        if ok:
            inl, _ = inliers(rv, tv)
            if len(inl) >= max(min_inliers, init_frac * len(obj)):
                found = rv, tv, inl
    if found is None:
        ok, rv, tv, inl = cv2.solvePnPRansac(obj, img, K, None, iterationsCount=iters, reprojectionError=thr,
                                             confidence=confidence, flags=cv2.SOLVEPNP_SQPNP)
        if not ok or inl is None or len(inl) < min_inliers:
            return None, np.zeros(0, int) if inl is None else inl.reshape(-1), fail
        found = rv, tv, inl.reshape(-1)
    rv, tv, inl = found
    err = np.zeros(len(obj))
    for _ in range(rounds):
        rv, tv = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rv, tv)
        inl, err = inliers(rv, tv)
        if len(inl) < min_inliers:
            return None, inl, fail
    R, _ = cv2.Rodrigues(rv)
    return se3(R, tv.reshape(3)), inl, float(np.median(err[inl]))
