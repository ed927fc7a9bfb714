"""Depth from a separate depth camera, mapped into the colour camera before anything else runs.

Many RGB-D recordings (Kinect v1, raw Azure Kinect or RealSense streams, 7-Scenes) store depth as
the depth sensor saw it: its own intrinsics, a few centimetres beside the colour camera. Sampling
such depth at colour pixels pairs each colour point with a neighbouring surface, which biases every
pose and lift downstream. With ``depth_K`` and ``color_from_depth`` in the sidecar, each depth pixel
is lifted with ``depth_K``, moved into the colour camera (``p_color = color_from_depth @ p_depth``,
metres, OpenCV axes) and projected with the colour ``K``; the nearest surface wins where several
land on one pixel. Both cameras are taken as pinhole (the colour one after undistortion).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.io.base import BaseSource, Source
from traceforge.types import Frame

log = logging.getLogger(__name__)


class DepthToColor:
    """Maps depth images of one depth camera into one colour camera; the per-pixel rays are computed
    once, so a frame costs a few vector operations and a z-buffer (a few ms at 640x480)."""

    def __init__(self, depth_K: np.ndarray, K: np.ndarray, color_from_depth: np.ndarray,
                 depth_shape: tuple[int, int], size: tuple[int, int]):
        hd, wd = depth_shape
        vv, uu = np.mgrid[0:hd, 0:wd]
        # Colour-camera direction of each depth pixel's ray, per metre of depth-camera z.
        rays = geo.lift(np.stack([uu, vv], -1).astype(np.float64), np.ones((hd, wd)), depth_K)
        self.rays = np.ascontiguousarray((rays @ color_from_depth[:3, :3].T).reshape(-1, 3).T, np.float32)  # (3, N)
        self.t = color_from_depth[:3, 3].astype(np.float32)
        self.K = np.asarray(K, np.float64)
        self.depth_shape, self.size = depth_shape, size

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        if depth.shape != self.depth_shape:
            raise ValueError(f"depth image is {depth.shape[::-1]}, expected {self.depth_shape[::-1]}")
        W, H = self.size
        zd = depth.reshape(-1).astype(np.float32, copy=False)
        # Whole rows rather than masked points: boolean indexing costs more than the arithmetic.
        x, y, z = self.rays * zd + self.t[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = np.float32(1.0) / z
            u = np.rint(x * iz * np.float32(self.K[0, 0]) + np.float32(self.K[0, 2]))
            v = np.rint(y * iz * np.float32(self.K[1, 1]) + np.float32(self.K[1, 2]))
        ok = (zd > 0) & (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        flat = (v * np.float32(W) + u)[ok].astype(np.int64)  # exact: below 2**24
        out = np.full(H * W, np.inf, np.float32)
        np.minimum.at(out, flat, z[ok])  # z-buffer: the nearest surface wins
        out = out.reshape(H, W)
        holes = np.isinf(out)
        # A pixel left empty between splatted neighbours (the colour camera sampling finer than the
        # depth camera) takes the nearest of its 3x3 neighbours, but only inside a surface: at least
        # 5 of its 8 neighbours have depth. Larger gaps (occlusion, no data) stay unknown.
        near = cv2.erode(out, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
        n_valid = cv2.filter2D((~holes).astype(np.float32), -1, np.ones((3, 3), np.float32),
                               borderType=cv2.BORDER_CONSTANT)
        fill = holes & (n_valid >= 4.5)
        out[fill] = near[fill]
        out[np.isinf(out)] = 0
        return out


class RegisteredDepthSource(BaseSource):
    """Wraps a source whose depth comes from its own camera (``info.extra['depth_K']``,
    ``info.extra['color_from_depth']``) and yields depth registered to the colour camera."""

    def __init__(self, inner: Source):
        self.inner = inner
        self.info = inner.info
        if self.info.K is None:
            raise ValueError("registering depth needs the colour camera's K")
        self._depth_K = np.asarray(self.info.extra["depth_K"], np.float64)
        self._T = np.asarray(self.info.extra["color_from_depth"], np.float64)
        self.info.extra["depth_registered"] = True
        log.info("%s: registering depth from its own camera (depth K %s, colour from depth t %s m)",
                 self.info.path, np.round(self._depth_K[[0, 1, 0, 1], [0, 1, 2, 2]], 2).tolist(),
                 np.round(self._T[:3, 3], 4).tolist())

    def frames(self) -> Iterator[Frame]:
        K, size = np.asarray(self.info.K, np.float64), (self.info.width, self.info.height)
        to_color = None
        for f in self.inner.frames():
            if f.depth is not None:
                if to_color is None:
                    to_color = DepthToColor(self._depth_K, K, self._T, f.depth.shape, size)
                f.depth = to_color(f.depth)
            yield f

    def close(self) -> None:
        self.inner.close()
