"""The data that flows between stages.

Conventions (owned by :mod:`traceforge.geometry`, repeated here where the data lives):

* Images are RGB ``uint8`` arrays of shape ``(H, W, 3)``.
* Pixel coordinates ``(u, v)``: u to the right, v down, the centre of the top-left pixel at
  ``(0, 0)`` (OpenCV's convention).
* Depth is ``float32`` metres along the camera's optical axis (z), shape ``(H, W)``; ``0`` or
  non-finite means unknown.
* Cameras use OpenCV axes (x right, y down, z forward). Poses are ``cam_from_X`` 4x4 matrices:
  ``cam_from_ref @ [p_ref, 1] = [p_cam, 1]``.
* Track arrays are time-major: ``uv`` ``(T, N, 2)``, ``vis`` ``(T, N)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class SourceInfo:
    """What is known about an input before its frames are decoded."""

    path: Path
    kind: str  # "video", "images", "tum", "mcap"
    fps: float
    width: int
    height: int
    n_frames: int | None = None  # None when the container does not say
    K: np.ndarray | None = None  # (3, 3) intrinsics from the recording or the sidecar
    dist: np.ndarray | None = None  # OpenCV distortion coefficients, if any
    has_depth: bool = False
    depth_source: str | None = None  # e.g. "tum-png-5000", "mcap:/camera/depth"
    segments: list["Segment"] = field(default_factory=list)  # from the sidecar or recording
    instruction: str | None = None  # video-level human instruction
    extra: dict[str, Any] = field(default_factory=dict)  # reader specific details (topics...)


@dataclass
class Segment:
    """A human-given segment: half-open frame range ``[start, end)``."""

    start: int
    end: int
    instruction: str | None = None


@dataclass
class Frame:
    """One decoded frame."""

    index: int  # 0-based index in the source
    time: float  # seconds from the start of the source
    rgb: np.ndarray  # (H, W, 3) uint8, RGB
    depth: np.ndarray | None = None  # (H, W) float32 metres, 0 = unknown; None if no depth stream
    depth_time: float | None = None  # the depth image's own time (same clock as ``time``); None = ``time``


@dataclass
class Chunk:
    """A span of the source processed together: frames ``[start, end)``. Its geometry (depth, poses) is
    estimated once; each of its query frames makes one triplet (:mod:`traceforge.triplets`)."""

    index: int
    start: int
    end: int
    instructions: list[str] = field(default_factory=list)  # human-written, kept verbatim
    origin: str = "fixed"  # "sidecar", "fixed", "events"

    @property
    def n_frames(self) -> int:
        return self.end - self.start


@dataclass
class Clip:
    """The decoded frames of one chunk, stacked."""

    chunk: Chunk
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB (or frames picked from one without a copy: tracking.schedule.Picked)
    depth: np.ndarray | None  # (T, H, W) float32 metres, 0 = unknown; None without a depth stream
    indices: np.ndarray  # (T,) int source frame indices
    fps: float
    cache: dict = field(default_factory=dict, repr=False)  # derived per-frame data shared by stages
    times: np.ndarray | None = None  # (T,) colour times, seconds; None = frames evenly at ``fps``
    depth_times: np.ndarray | None = None  # (T,) each depth image's own time; None = ``times``
    queries: tuple[int, ...] = (0,)  # the query frames, indices into the clip (0 = the chunk's start);
    # a backend with dense depth only where asked computes it at these frames
    after: np.ndarray | None = None  # (C, H, W, 3) context frames that follow the chunk (may be empty),
    # for backends that estimate the chunk's cameras with frames beyond it

    @property
    def size(self) -> tuple[int, int]:
        """(W, H)."""
        return int(self.frames.shape[2]), int(self.frames.shape[1])


@dataclass
class Tracks:
    """Point tracks over a clip. Point k of the query set is column k."""

    uv: np.ndarray  # (T, N, 2) float32 pixels in each frame's own image
    vis: np.ndarray  # (T, N) bool: tracked and visible in that frame
    tracker: str = ""
    # (T, N) float32 in [0, 1]: how the position is held. 0 where not visible; for "flowlk", the
    # match score against the reference patch when the point's own texture pins it (>= 0.5) and
    # ``track.carried_conf`` when dense flow or its neighbours carry it. None: 1.0 where visible.
    conf: np.ndarray | None = None

    def __post_init__(self):
        if self.conf is None:
            self.conf = self.vis.astype(np.float32)


@dataclass
class Cameras:
    """Depth and camera motion of one clip, as a camera backend estimated them.

    ``ok`` False means the backend could not give reliable 3D: the chunk becomes 2D with ``reason``.
    """

    ok: bool
    K: np.ndarray | None = None  # (3, 3)
    cam_from_ref: np.ndarray | None = None  # (T, 4, 4), cam_from_ref[0] = identity
    depth: np.ndarray | None = None  # (T, H, W) float32, metres when scale == "metric"
    scale: str | None = None  # "metric", "relative" or None
    depth_source: str | None = None
    pose_source: str | None = None
    quality: dict[str, Any] = field(default_factory=dict)
    reason: str | None = None
    point_depth: np.ndarray | None = None  # optional (T, N) depth at tracked points (backends that
    # estimate depth only at the tracks, or correct it for timing); NaN = unknown. Used instead of
    # sampling ``depth``.
    row_rotvec: np.ndarray | None = None  # optional (T, 3) rolling shutter: the camera rotation
    # (rotation vector, camera frame) from the middle row to the last; image row v was seen at pose
    # ``exp(row_rotvec * (v / (H - 1) - 0.5) * 2) @ cam_from_ref`` (see camera/_timing.py).


@dataclass
class TripletResult:
    """Everything written for one triplet: one query frame f of a chunk, its trace over ``[f, end)``."""

    chunk: Chunk
    query: int  # index of the query frame in the chunk's list of query frames
    ref_frame: int  # f, the source index of the query (reference) frame
    mode: str  # "3d" or "2d"
    trace: np.ndarray  # (400, 32, 3) float32 u, v, Z in frame f's camera
    valid: np.ndarray  # (400, 32) bool
    raw: dict[str, np.ndarray]  # frames f..end-1, uv, vis, conf, uvz_ref, cam_from_ref (relative to f)
    ref_rgb: np.ndarray  # (H, W, 3) frame f
    ref_depth: np.ndarray | None  # (H, W) metres, frame f
    K: np.ndarray | None
    meta: dict[str, Any]
