"""Per-frame work shared by every query grid tracked through one clip, cached in ``clip.cache``.

Grey frames at the working resolution, their blurred copies and dense DIS flow between consecutive
frames are computed once per clip on first use, so a second ``track`` call on the same clip (another
query grid, e.g. one started at a later frame) reuses them. The full-resolution grey conversion is
the one every tracking stage shares (:func:`traceforge.tracking.lk.gray_frames`).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..types import Clip
from .lk import gray_frames

_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


ROW = 256  # points per row of a flow-sampling map
FEATURES = 1000  # ORB features a frame, for re-anchoring a grid's static layer (:func:`._layers.feature_homography`)


def work_scale(size: tuple[int, int], work_size: int) -> float:
    """Scale from source to working pixels: the long side capped at ``work_size`` (never upscaled)."""
    return min(1.0, work_size / max(size)) if work_size > 0 else 1.0


def to_work(uv: np.ndarray, s: float) -> np.ndarray:
    """Source pixels -> working pixels (pixel centres at integers in both)."""
    return (uv + 0.5) * s - 0.5


def to_source(uv: np.ndarray, s: float) -> np.ndarray:
    return (uv + 0.5) / s - 0.5


class FrameStore:
    """Lazily computed per-frame data of one clip at one working scale."""

    def __init__(self, clip: Clip, scale: float, flow_scale: float, preset: str):
        if preset not in _PRESETS:
            raise ValueError(f"track.flow_preset {preset!r}: expected one of {', '.join(_PRESETS)}")
        self.clip, self.scale, self.flow_scale = clip, scale, flow_scale
        self.preset = preset
        self._grey: dict[int, np.ndarray] = {}
        self._blur: dict[int, np.ndarray] = {}
        self._grad: dict[int, np.ndarray] = {}
        self._flow: dict[tuple[int, int], np.ndarray] = {}
        self._dis = None
        self._feat: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._orb = None

    @classmethod
    def of(cls, clip: Clip, scale: float, flow_scale: float, preset: str) -> "FrameStore":
        key = ("flowlk", round(scale, 6), round(flow_scale, 6), preset)
        if key not in clip.cache:
            clip.cache[key] = cls(clip, scale, flow_scale, preset)
        return clip.cache[key]

    def grey(self, t: int) -> np.ndarray:
        """uint8 grey frame t at the working resolution."""
        if t not in self._grey:
            if self.scale < 1.0:  # one frame at a time: the clip's full-size grey frames are not kept
                g = cv2.cvtColor(self.clip.frames[t], cv2.COLOR_RGB2GRAY)  # as gray_frames converts
                g = cv2.resize(g, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
            else:
                g = gray_frames(self.clip)[t]
            self._grey[t] = g
        return self._grey[t]

    def blurred(self, t: int) -> np.ndarray:
        """Grey frame t blurred by ``sigma`` :data:`._patch.BLUR` (the blur-robust match score)."""
        if t not in self._blur:
            from ._patch import BLUR

            self._blur[t] = cv2.GaussianBlur(self.grey(t), (0, 0), BLUR)
        return self._blur[t]

    def refs(self, gid: np.ndarray):
        """The :class:`._patch.Refs` of points of reference frames ``gid`` (N,): their grey and
        blurred frames by index."""
        from ._patch import Refs

        frames = np.unique(gid).tolist()
        return Refs({r: self.grey(r) for r in frames}, {r: self.blurred(r) for r in frames}, np.asarray(gid))

    def planes_stack(self, t: int) -> np.ndarray:
        """(H, W, 3) float32: :meth:`blurred` frame t and its gradient (:func:`._planes.stack`). Only
        the latest frame's is kept: it is read only in its own frame, and at 12 bytes a working
        pixel a chunk's worth was the largest of the tracker's caches (280 MB for 100 frames at
        640x360)."""
        if t not in self._grad:
            from ._planes import stack

            self._grad = {t: stack(self.blurred(t))}
        return self._grad[t]

    def flow(self, a: int, b: int) -> np.ndarray:
        """Dense DIS flow (H, W, 2) from frame a to frame b in working pixels, computed at
        ``flow_scale`` of the working resolution (flow is smooth; full resolution buys little)."""
        if (a, b) not in self._flow:
            if self._dis is None:
                self._dis = cv2.DISOpticalFlow_create(_PRESETS[self.preset])
            fa, fb = self.grey(a), self.grey(b)
            if self.flow_scale < 1.0:
                fa, fb = (cv2.resize(x, None, fx=self.flow_scale, fy=self.flow_scale, interpolation=cv2.INTER_AREA)
                          for x in (fa, fb))
            f = self._dis.calc(fa, fb, None)
            if self.flow_scale < 1.0:
                f = f / self.flow_scale
            self._flow[(a, b)] = f
        return self._flow[(a, b)]

    def features(self, t: int) -> tuple[np.ndarray, np.ndarray | None]:
        """ORB keypoints (n, 2) in working pixels and their descriptors (n, 32) uint8 (None when
        there are none) of frame t, detected at half the working resolution: twice as fast, and the
        alignment that follows refines to a fraction of a pixel (on fr1_rpy's 17 overlapping
        windows, re-anchoring at every frame, delta_avg 0.684 at full resolution, 0.685 at half)."""
        if t not in self._feat:
            if self._orb is None:
                self._orb = cv2.ORB_create(nfeatures=FEATURES)
            g = cv2.resize(self.grey(t), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            kp, des = self._orb.detectAndCompute(g, None)
            xy = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
            self._feat[t] = (to_source(xy, 0.5), des)  # half-size pixels -> working pixels
        return self._feat[t]

    def sample_flow(self, a: int, b: int, uv: np.ndarray) -> np.ndarray:
        """Flow a->b (N, 2) at working-pixel positions ``uv`` (bilinear, border replicated)."""
        if not len(uv):
            return np.zeros((0, 2), np.float32)
        f = self.flow(a, b)
        s = self.flow_scale
        n = len(uv)
        # The map is laid out ROW points wide: cv2.remap refuses maps of more than 32767 rows, and
        # many query grids of a long chunk sample tens of thousands of points at once.
        rows = -(-n // ROW)
        m = np.zeros((rows * ROW, 2), np.float32)
        m[:n] = to_work(uv.astype(np.float32), s)
        m = m.reshape(rows, ROW, 2)
        out = cv2.remap(f, m[..., 0].copy(), m[..., 1].copy(), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1, 2)[:n]
