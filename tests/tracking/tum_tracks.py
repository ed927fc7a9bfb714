"""Ground-truth 2D tracks of a static TUM RGB-D scene from its depth and motion-capture poses.

The tracker sees frames as the pipeline reads them: the sidecar's lens distortion removed
(``traceforge.io.base.UndistortedSource``, same K), so the ground truth lives in undistorted pixels.
Depth is registered to the distorted colour image, so each depth pixel is first undistorted
(``cv2.undistortPoints``), lifted with its depth and moved to the world with the colour camera's
pose at the depth image's own time; projecting every such cloud into colour frame t (pinhole K,
pose at the colour time) gives a z-buffer per frame. A query pixel of the reference frame is lifted
with that frame's z-buffer and projected into every frame. It is visible where it lands inside the
part of the undistorted image that has data and no nearer surface of that frame's z-buffer covers
it; where the z-buffer has a hole, the pair is unknown and not scored.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.geometry import quat_to_matrix
from traceforge.io.tum import associate, read_tum_list

Z_TOL_M, Z_TOL_REL = 0.03, 0.03  # a surface this much nearer than the point covers it


def read_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM ``timestamp tx ty tz qx qy qz qw`` lines -> (times (N,), camera-to-world (N, 4, 4))."""
    v = np.loadtxt(path, comments="#")
    T = np.tile(np.eye(4), (len(v), 1, 1))
    T[:, :3, :3] = quat_to_matrix(v[:, 4:8])
    T[:, :3, 3] = v[:, 1:4]
    return v[:, 0], T


def _at(times: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(times, t), 1, len(times) - 1)
    i = np.where(np.abs(times[i - 1] - t) < np.abs(times[i] - t), i - 1, i)
    assert np.all(np.abs(times[i] - t) < 1e-3), "a frame has no pose at its timestamp"
    return poses[i]


class TumGroundTruth:
    """Per-frame z-buffers of a TUM folder (frames as the reader pairs them), built on demand."""

    def __init__(self, folder: Path, K: np.ndarray, dist: np.ndarray):
        rgb_ts, _ = read_tum_list(folder / "rgb.txt")
        depth_ts, depth_files = read_tum_list(folder / "depth.txt")
        match = associate(rgb_ts, depth_ts)
        keep = np.flatnonzero(match >= 0)
        self.folder, self.K, self.dist = folder, K, dist
        self.depth_files = [folder / depth_files[match[i]] for i in keep]
        self.c2w_rgb = _at(*read_poses(folder / "groundtruth_per_frame_corrected.txt"), rgb_ts[keep])
        self.c2w_depth = _at(*read_poses(folder / "groundtruth_depth_times_corrected.txt"), depth_ts[match[keep]])
        first = cv2.imread(str(self.depth_files[0]), cv2.IMREAD_UNCHANGED)
        self.h, self.w = first.shape
        u, v = np.meshgrid(np.arange(self.w, dtype=np.float64), np.arange(self.h, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        self._rays = cv2.undistortPoints(pix, K, dist).reshape(-1, 2)  # normalised, per depth pixel
        mx, my = cv2.initUndistortRectifyMap(K, dist, None, K, (self.w, self.h), cv2.CV_32FC1)
        ones = np.ones((self.h, self.w), np.uint8)
        self.valid = cv2.remap(ones, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT) > 0
        self._zbuf: dict[int, np.ndarray] = {}

    def zbuffer(self, t: int) -> np.ndarray:
        """(H, W) z (m) in colour frame t's undistorted pixels; 0 = no surface known."""
        if t not in self._zbuf:
            z = cv2.imread(str(self.depth_files[t]), cv2.IMREAD_UNCHANGED).astype(np.float64).ravel() / 5000.0
            ok = z > 0
            cam = np.concatenate([self._rays[ok] * z[ok, None], z[ok, None]], 1)
            world = geo.transform(self.c2w_depth[t], cam)
            uv, zc = self._project(world, t)
            zb = np.full(self.h * self.w, np.inf)
            for du in (0, 1):  # splat to the 4 surrounding pixels so the cloud leaves no pinholes
                for dv in (0, 1):
                    ui, vi = np.floor(uv[:, 0]).astype(np.int64) + du, np.floor(uv[:, 1]).astype(np.int64) + dv
                    m = (zc > 0) & (ui >= 0) & (vi >= 0) & (ui < self.w) & (vi < self.h)
                    np.minimum.at(zb, vi[m] * self.w + ui[m], zc[m])
            zb[~np.isfinite(zb)] = 0.0
            self._zbuf[t] = zb.reshape(self.h, self.w)
        return self._zbuf[t]

    def _project(self, world: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
        cam = geo.transform(np.linalg.inv(self.c2w_rgb[t]), world)
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y, K = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2], self.K
            uv = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 0] * x + K[1, 1] * y + K[1, 2]], 1)
        return uv, cam[:, 2]

    def tracks(self, ref: int, end: int, queries: np.ndarray) -> dict:
        """Ground truth of query pixels (N, 2) of frame ``ref`` over frames ref..end-1: ``uv``
        (T, N, 2), ``vis`` (T, N), ``known`` (T, N) (False where the answer is not known)."""
        zr = self.zbuffer(ref)
        ui = np.clip(np.rint(queries[:, 0]).astype(int), 0, self.w - 1)
        vi = np.clip(np.rint(queries[:, 1]).astype(int), 0, self.h - 1)
        z = zr[vi, ui]
        has = z > 0
        cam = np.concatenate([(queries - self.K[:2, 2]) / np.diag(self.K)[:2] * z[:, None], z[:, None]], 1)
        world = geo.transform(self.c2w_rgb[ref], cam)
        T, N = end - ref, len(queries)
        uv = np.zeros((T, N, 2))
        vis = np.zeros((T, N), bool)
        known = np.zeros((T, N), bool)
        for j, t in enumerate(range(ref, end)):
            p, zc = self._project(world, t)
            uv[j] = p
            inside = (zc > 0) & np.all((p >= 0) & (p <= [self.w - 1, self.h - 1]), 1)
            pi = np.clip(np.rint(np.nan_to_num(p)).astype(int), 0, [self.w - 1, self.h - 1])
            inside &= self.valid[pi[:, 1], pi[:, 0]]
            zb = self.zbuffer(t)[pi[:, 1], pi[:, 0]]
            covered = (zb > 0) & (zc > zb + np.maximum(Z_TOL_M, Z_TOL_REL * zb))
            vis[j] = inside & (zb > 0) & ~covered
            known[j] = has & (~inside | (zb > 0))
        return {"uv": uv, "vis": vis, "known": known}
