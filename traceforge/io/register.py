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

import numpy as np

from traceforge import geometry as geo
from traceforge.io.base import BaseSource, Source
from traceforge.types import Frame

log = logging.getLogger(__name__)


def register_depth(depth: np.ndarray, depth_K: np.ndarray, K: np.ndarray, color_from_depth: np.ndarray,
                   size: tuple[int, int]) -> np.ndarray:
    """Depth (H_d, W_d) metres in the depth camera -> (H, W) float32 metres in the colour camera.

    ``size`` is the colour image's (W, H). 0 = unknown, in and out. A pixel left empty between
    splatted neighbours (the colour camera sampling finer than the depth camera) takes the nearest
    of its 3x3 neighbours, so registration does not punch a grid of holes into surfaces.
    """
    W, H = size
    hd, wd = depth.shape
    vv, uu = np.mgrid[0:hd, 0:wd]
    m = depth > 0
    p = geo.transform(color_from_depth, geo.lift(np.stack([uu[m], vv[m]], -1).astype(np.float64),
                                                 depth[m].astype(np.float64), depth_K))
    uvz = geo.project(p, K)
    u, v, z = np.round(uvz[:, 0]), np.round(uvz[:, 1]), uvz[:, 2]
    ok = np.isfinite(u) & (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    flat = (v[ok] * W + u[ok]).astype(np.int64)
    z = z[ok]
    order = np.lexsort((z, flat))  # by pixel, nearest first
    first = np.unique(flat[order], return_index=True)[1]
    out = np.zeros(H * W, np.float32)
    out[flat[order][first]] = z[order][first]
    out = out.reshape(H, W)
    holes = out == 0
    if holes.any():
        big = np.float32(np.inf)
        pad = np.pad(np.where(holes, big, out), 1, constant_values=big)
        near = np.min([pad[1 + dy:H + 1 + dy, 1 + dx:W + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
        # Only holes inside a surface: at least 5 of the 8 neighbours have depth.
        n_valid = sum((pad[1 + dy:H + 1 + dy, 1 + dx:W + 1 + dx] < big).astype(np.int8)
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)
        fill = holes & (n_valid >= 5)
        out[fill] = near[fill]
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
        for f in self.inner.frames():
            if f.depth is not None:
                f.depth = register_depth(f.depth, self._depth_K, K, self._T, size)
            yield f

    def close(self) -> None:
        self.inner.close()
