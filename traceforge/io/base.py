"""The reader protocol, and the pieces every reader shares.

A reader opens one input and yields :class:`~traceforge.types.Frame` objects one at a time, so a
long recording is never held in memory whole.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from traceforge.types import Frame, SourceInfo

log = logging.getLogger(__name__)


@runtime_checkable
class Source(Protocol):
    """One opened input.

    ``frames()`` yields frames in order with ``Frame.index`` 0, 1, ...; ``rgb`` is (H, W, 3)
    uint8 RGB, ``depth`` (H, W) float32 metres (0 = unknown) or None without a depth stream.
    """

    info: SourceInfo

    def frames(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


class BaseSource:
    """Common plumbing: context manager and a no-op close."""

    info: SourceInfo

    def frames(self) -> Iterator[Frame]:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        i = self.info
        return f"<{type(self).__name__} {i.path} {i.width}x{i.height} @{i.fps:.3g} fps>"


def fps_from_stamps(stamps: np.ndarray, default: float = 30.0) -> tuple[float, bool]:
    """(fps, assumed) from frame timestamps in seconds: the inverse median step.

    Estimates within 0.05 % of a standard rate (an integer, or NTSC's n * 1000/1001) are snapped to
    it: recorded stamps are rounded (TUM writes 6 decimals), which would otherwise give 30.0002.
    """
    steps = np.diff(np.asarray(stamps, dtype=np.float64))
    steps = steps[steps > 0]
    if not len(steps):
        return default, True
    fps = float(1.0 / np.median(steps))
    for nice in (round(fps), round(fps * 1.001) / 1.001):
        if nice > 0 and abs(fps - nice) < 5e-4 * nice:
            return float(nice), False
    return fps, False


def has_distortion(dist: np.ndarray | None) -> bool:
    return dist is not None and bool(np.any(np.asarray(dist, dtype=np.float64) != 0))


class UndistortedSource(BaseSource):
    """Wraps a source whose camera has lens distortion and yields pinhole frames.

    Downstream stages assume a pinhole camera, so distortion is removed here once. The output keeps
    the same size and the same ``K`` (``cv2.initUndistortRectifyMap`` with ``newCameraMatrix=K``);
    rgb is resampled bilinearly, depth with nearest neighbour so no depth values are invented
    across object edges. After wrapping, ``info.dist`` is None, the original coefficients are in
    ``info.extra['dist_removed']`` and ``info.extra['undistorted']`` is True.
    """

    def __init__(self, inner: Source):
        self.inner = inner
        self.info = inner.info
        if self.info.K is None:
            raise ValueError("undistortion needs K")
        dist = np.asarray(self.info.dist, dtype=np.float64).ravel()
        K = np.asarray(self.info.K, dtype=np.float64)
        size = (self.info.width, self.info.height)
        self._maps = cv2.initUndistortRectifyMap(K, dist, None, K, size, cv2.CV_32FC1)
        self.info.extra["dist_removed"] = dist.tolist()
        self.info.extra["undistorted"] = True
        self.info.dist = None
        log.info("%s: removing lens distortion %s", self.info.path, np.round(dist, 5).tolist())

    def frames(self) -> Iterator[Frame]:
        mx, my = self._maps
        for f in self.inner.frames():
            if f.rgb.shape[:2] != mx.shape:
                raise ValueError(f"frame {f.index} has size {f.rgb.shape[1::-1]}, expected "
                                 f"{mx.shape[::-1]}")
            f.rgb = cv2.remap(f.rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            if f.depth is not None and not self.info.extra.get("depth_registered"):
                # registered depth (traceforge.io.register) is already in the pinhole colour camera
                f.depth = cv2.remap(f.depth, mx, my, cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            yield f

    def close(self) -> None:
        self.inner.close()
