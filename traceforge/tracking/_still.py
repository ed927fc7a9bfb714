"""Points whose evidence did not change are held, not measured again (:mod:`.flowlk`).

A point is aligned, scored and judged (visible or covered) again in every frame. Where nothing
moved around it (a camera at rest: the background of a fixed robot or tripod camera, and what a
resting arm covers) that work gives back the same place and the same verdict, up to the video's
noise. So each point keeps the blurred patch at its place in the frame it was last measured in; in
a later frame, a point whose flow at its place is below ``track.still_flow_px`` and whose patch
there differs from that kept patch by less than ``track.still_grey`` (weighted mean, and nowhere by
more than :data:`MAX_FACTOR` times that) keeps its place, visibility, confidence and map from the
frame before: what its verdict rested on has not changed. The comparison is with the frame of its last alignment, not the frame
before, so a slow change (light, a shadow) adds up and ends the hold.
"""

from __future__ import annotations

import numpy as np

from . import _tiles
from ._patch import _weights
from ._tiles import Layout

MAX_FACTOR = 6.0  # the largest single-pixel difference allowed, in units of ``still_grey``


class Still:
    """The kept patches of N points (working-resolution blurred grey, (2 half + 1)^2 each)."""

    def __init__(self, N: int, half: int, grey: float, flow_px: float):
        self.half, self.grey, self.flow_px = half, float(grey), float(flow_px)
        s = 2 * half + 1
        self.patch = np.zeros((N, s, s), np.float32) if grey > 0 else np.zeros((0, s, s), np.float32)
        self.has = np.zeros(N, bool)

    def _patches(self, img: np.ndarray, pos: np.ndarray) -> np.ndarray:
        lay = Layout.of(None, len(pos))
        return _tiles.per_point(_tiles.mosaic(img, lay, pos, self.half), lay)

    def keep(self, blurred: np.ndarray, idx: np.ndarray, pos: np.ndarray) -> None:
        """Points ``idx`` were measured at ``pos`` (n, 2; NaN: no place) in the frame ``blurred``."""
        if self.grey <= 0 or not len(idx):
            return
        ok = np.all(np.isfinite(pos), 1)
        self.patch[idx[ok]] = self._patches(blurred, pos[ok])
        self.has[idx] = ok

    def held(self, blurred: np.ndarray, idx: np.ndarray, pos: np.ndarray, flow: np.ndarray) -> np.ndarray:
        """(len(idx),) bool: which of points ``idx``, at ``pos`` a frame ago and moved by
        ``flow`` (n, 2) since, are held there in the frame ``blurred``."""
        out = np.zeros(len(idx), bool)
        if self.grey <= 0 or not len(idx):
            return out
        cand = np.flatnonzero(self.has[idx] & (np.abs(flow).max(axis=1) < self.flow_px)
                              & np.all(np.isfinite(pos), 1))
        if not len(cand):
            return out
        d = np.abs(self._patches(blurred, pos[cand]) - self.patch[idx[cand]])
        w = _weights(self.half)
        mean = np.einsum("nij,i,j->n", d, w, w)
        out[cand] = (mean < self.grey) & (d.max(axis=(1, 2)) < MAX_FACTOR * self.grey)
        return out
