"""TUM RGB-D folders: ``rgb.txt``, ``depth.txt`` (lines ``timestamp filename``, ``#`` comments).

Each rgb frame is paired with the depth image nearest in time; rgb frames with no depth within
``MAX_DT`` (0.02 s) are dropped and counted in ``info.extra['dropped_unmatched']``. Depth PNGs are
uint16 at 5000 per metre (0 = invalid). Intrinsics come from ``calibration.txt`` (one line
``fx fy cx cy``, optionally followed by OpenCV distortion coefficients) or the sidecar. The fps is
the inverse median rgb timestamp step. Each frame keeps its depth image's own time
(``Frame.depth_time``): the pair is up to ``MAX_DT`` apart. ``info.extra['timestamps']`` holds the absolute rgb
timestamps (seconds) of the frames ``frames()`` yields, so they can be matched to
``groundtruth.txt`` (read with :func:`read_tum_groundtruth`; the reader itself does not use it).
No undistortion happens here.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from traceforge.geometry import matrix_to_quat, quat_to_matrix

from traceforge.io.base import BaseSource, fps_from_stamps
from traceforge.io.errors import InputError
from traceforge.io.images import read_rgb
from traceforge.io.readers import Reader, register
from traceforge.types import Frame, SourceInfo

log = logging.getLogger(__name__)

MAX_DT = 0.02  # seconds; the tolerance of the TUM benchmark's associate.py
DEPTH_SCALE = 5000.0  # TUM depth PNG units per metre
DEFAULT_FPS = 30.0


def detect(path: Path) -> bool:
    return path.is_dir() and (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()


def _read_rows(path: Path, n_min: int) -> list[list[str]]:
    """Non-comment lines of a TUM text file split on whitespace, each with >= n_min fields."""
    if not path.is_file():
        raise InputError(path, "file not found")
    rows = []
    for no, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < n_min:
            raise InputError(path, f"line {no}: expected at least {n_min} values, got {line!r}")
        rows.append(parts)
    return rows


def read_tum_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``timestamp filename`` lines -> (timestamps (N,) float64 seconds, filenames)."""
    rows = _read_rows(path, 2)
    try:
        ts = np.array([float(r[0]) for r in rows], dtype=np.float64)
    except ValueError as e:
        raise InputError(path, f"a timestamp is not a number ({e})") from e
    return ts, [r[1] for r in rows]


def associate(rgb_ts: np.ndarray, depth_ts: np.ndarray, max_dt: float = MAX_DT) -> np.ndarray:
    """For each rgb time, the index of the nearest depth time, or -1 if none within ``max_dt``."""
    if len(depth_ts) == 0:
        return np.full(len(rgb_ts), -1, dtype=np.int64)
    order = np.argsort(depth_ts, kind="stable")
    d = depth_ts[order]
    j = np.clip(np.searchsorted(d, rgb_ts), 1, len(d) - 1) if len(d) > 1 else np.zeros(
        len(rgb_ts), dtype=np.int64)
    lo = np.maximum(j - 1, 0)
    pick = np.where(np.abs(d[lo] - rgb_ts) <= np.abs(d[j] - rgb_ts), lo, j)
    best = order[pick]
    return np.where(np.abs(depth_ts[best] - rgb_ts) <= max_dt, best, -1)


def read_calibration(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``fx fy cx cy [d0 d1 ...]`` -> (K (3, 3), dist or None)."""
    rows = _read_rows(path, 4)
    try:
        v = [float(x) for x in rows[0]]
    except (IndexError, ValueError) as e:
        raise InputError(path, "expected one line 'fx fy cx cy' of numbers") from e
    fx, fy, cx, cy = v[:4]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    return K, (np.array(v[4:], dtype=np.float64) if len(v) > 4 else None)


def tum_frame_timestamps(folder: Path) -> np.ndarray:
    """Absolute rgb timestamps (N,) of the frames the reader yields (after association)."""
    return np.asarray(TumSource(Path(folder)).info.extra["timestamps"], dtype=np.float64)


def read_tum_groundtruth(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """``groundtruth.txt`` -> (timestamps (N,) s, world_from_cam i.e. camera-to-world (N, 4, 4)).

    Lines are ``timestamp tx ty tz qx qy qz qw``; translation in metres.
    """
    path = Path(folder) / "groundtruth.txt"
    try:
        v = np.array([[float(x) for x in r[:8]] for r in _read_rows(path, 8)], dtype=np.float64)
    except ValueError as e:
        raise InputError(path, f"a value is not a number ({e})") from e
    T = np.tile(np.eye(4), (len(v), 1, 1))
    if len(v):
        T[:, :3, :3] = quat_to_matrix(v[:, 4:8])
        T[:, :3, 3] = v[:, 1:4]
    return v[:, 0] if len(v) else np.zeros(0), T



def pose_lines(stamps: list[str], world_from_cam: np.ndarray) -> str:
    """``groundtruth.txt`` rows ``timestamp tx ty tz qx qy qz qw`` (camera-to-world, ``stamps`` as
    written), the layout :func:`read_tum_groundtruth` reads."""
    W = np.asarray(world_from_cam, np.float64)
    q = matrix_to_quat(W[:, :3, :3])
    return "".join(n + " " + " ".join(f"{v:.9f}" for v in (*w[:3, 3], *qi)) + "\n" for n, w, qi in zip(stamps, W, q))


class TumSource(BaseSource):
    def __init__(self, folder: Path):
        rgb_ts, rgb_files = read_tum_list(folder / "rgb.txt")
        depth_ts, depth_files = read_tum_list(folder / "depth.txt")
        if len(rgb_ts) == 0:
            raise InputError(folder / "rgb.txt", "lists no frames")
        match = associate(rgb_ts, depth_ts)
        keep = np.flatnonzero(match >= 0)
        dropped = len(rgb_ts) - len(keep)
        if len(keep) == 0:
            raise InputError(folder, f"no rgb frame has a depth image within {MAX_DT} s")
        if dropped:
            log.info("%s: dropped %d rgb frames with no depth within %.3f s",
                     folder, dropped, MAX_DT)
        self._rgb = [folder / rgb_files[i] for i in keep]
        self._depth = [folder / depth_files[match[i]] for i in keep]
        ts = rgb_ts[keep]
        self._t = ts - ts[0]
        # Each depth image keeps its own time: Kinect colour and depth are not simultaneous.
        self._td = depth_ts[match[keep]] - ts[0]
        first = read_rgb(self._rgb[0])
        h, w = first.shape[:2]
        fps, fps_assumed = fps_from_stamps(ts, DEFAULT_FPS)
        K = dist = None
        calib = folder / "calibration.txt"
        if calib.is_file():
            K, dist = read_calibration(calib)
        self.info = SourceInfo(
            path=folder, kind="tum", fps=fps, width=w, height=h, n_frames=len(keep), K=K,
            dist=dist, has_depth=True, depth_source="tum-png-5000",
            extra={"timestamps": ts.tolist(), "dropped_unmatched": int(dropped),
                   "fps_assumed": fps_assumed},
        )

    def frames(self) -> Iterator[Frame]:
        size = (self.info.height, self.info.width)
        for i, (pr, pd) in enumerate(zip(self._rgb, self._depth)):
            rgb = read_rgb(pr)
            raw = cv2.imread(str(pd), cv2.IMREAD_UNCHANGED)
            if raw is None:
                raise InputError(pd, "not a readable depth image")
            if raw.dtype != np.uint16 or raw.ndim != 2:
                raise InputError(pd, f"depth must be a 16-bit single-channel PNG, got "
                                     f"{raw.dtype} with shape {raw.shape}")
            if rgb.shape[:2] != size or raw.shape != size:
                raise InputError(pr, f"rgb {rgb.shape[1::-1]} / depth {raw.shape[::-1]} differ "
                                     f"from the first frame's size {size[::-1]}")
            depth = raw.astype(np.float32) / np.float32(DEPTH_SCALE)
            yield Frame(index=i, time=float(self._t[i]), rgb=rgb, depth=depth,
                        depth_time=float(self._td[i]))


def open_tum(folder: Path) -> TumSource:
    return TumSource(Path(folder))


register(Reader("tum", detect, lambda p, **_: open_tum(p), order=10, folder="whole",
                what="a TUM RGB-D folder with rgb.txt and depth.txt"))
