"""Sidecar JSON files: what a person knows about an input that the recording does not say.

Where it lives: ``<stem>.json`` beside a file input (``clip.mp4`` -> ``clip.json``); for a
folder input ``<folder>.json`` beside the folder, or ``traceforge.json`` inside it (the one
beside wins if both exist). Schema, every key optional::

    {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   or   "fx": .., "fy": .., "cx": .., "cy": ..,
     "dist": [k1, k2, p1, p2, k3, ...],           # OpenCV order
     "fps": 30,
     "depth_K": [[..], [..], [..]],               # depth from its own camera: its intrinsics, and
     "color_from_depth": [[r, r, r, tx], ..4 rows],  # p_color = color_from_depth @ p_depth (metres)
     "instruction": "video-level text",
     "segments": [{"frames": [start, end], "instruction": "..."},
                  {"seconds": [a, b], "instruction": "..."}]}

Frame ranges are half-open ``[start, end)``; seconds become ``round(a * fps), round(b * fps)``
with the final fps (the sidecar's if given, else the recording's). Sidecar values override the
recording's (logged). ``depth_K`` and ``color_from_depth`` come together; with them the depth is
mapped into the colour camera (:mod:`traceforge.io.register`) instead of being taken as registered.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from traceforge.io.errors import InputError
from traceforge.types import Segment, SourceInfo

log = logging.getLogger(__name__)

FOLDER_SIDECAR = "traceforge.json"


@dataclass
class Sidecar:
    path: Path
    K: np.ndarray | None = None  # (3, 3)
    dist: np.ndarray | None = None
    fps: float | None = None
    instruction: str | None = None
    segments: list[dict[str, Any]] = field(default_factory=list)  # {"frames"|"seconds", "instruction"}
    depth_K: np.ndarray | None = None  # (3, 3) of a separate depth camera
    color_from_depth: np.ndarray | None = None  # (4, 4) metres


def find_sidecar(path: Path) -> Path | None:
    """The sidecar file for an input, or None."""
    path = Path(path)
    if path.is_dir():
        beside = path.parent / (path.name + ".json")
        inside = path / FOLDER_SIDECAR
        if beside.is_file() and inside.is_file():
            log.warning("%s: both %s and %s exist; using %s", path, beside, inside, beside)
        return beside if beside.is_file() else inside if inside.is_file() else None
    cand = path.with_suffix(".json")
    return cand if cand.is_file() and cand != path else None


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_sidecar(path: Path) -> Sidecar:
    """Read and validate a sidecar; InputError naming the file and the field when it is wrong."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"sidecar cannot be read ({e})") from e
    except json.JSONDecodeError as e:
        raise InputError(path, f"sidecar is not valid JSON ({e})") from e
    if not isinstance(d, dict):
        raise InputError(path, "sidecar must be a JSON object")

    def bad(key: str, what: str):
        return InputError(path, f"sidecar field '{key}' {what}")

    sc = Sidecar(path=Path(path))
    if "K" in d:
        sc.K = _matrix(d["K"], 3)
        if sc.K is None:
            raise bad("K", "must be a 3x3 list of numbers")
    elif any(k in d for k in ("fx", "fy", "cx", "cy")):
        for k in ("fx", "fy", "cx", "cy"):
            if not _num(d.get(k)):
                raise bad(k, "must be a number (fx, fy, cx, cy are given together)")
        sc.K = np.array([[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1]], np.float64)
    if sc.K is not None and not (sc.K[0, 0] > 0 and sc.K[1, 1] > 0):
        raise bad("K", "needs positive focal lengths")
    _parse_depth_camera(d, sc, bad)
    if "dist" in d:
        v = d["dist"]
        if not (isinstance(v, list) and len(v) in (4, 5, 8, 12, 14) and all(_num(x) for x in v)):
            raise bad("dist", "must be a list of 4, 5, 8, 12 or 14 numbers (OpenCV order)")
        sc.dist = np.array(v, dtype=np.float64)
    if "fps" in d:
        if not (_num(d["fps"]) and d["fps"] > 0):
            raise bad("fps", "must be a positive number")
        sc.fps = float(d["fps"])
    if "instruction" in d:
        if not isinstance(d["instruction"], str):
            raise bad("instruction", "must be a string")
        sc.instruction = d["instruction"]
    segs = d.get("segments", [])
    if not isinstance(segs, list):
        raise bad("segments", "must be a list")
    for i, s in enumerate(segs):
        key = f"segments[{i}]"
        if not isinstance(s, dict) or ("frames" in s) == ("seconds" in s):
            raise bad(key, "must be an object with exactly one of 'frames' or 'seconds'")
        unit = "frames" if "frames" in s else "seconds"
        r = s[unit]
        ok = isinstance(r, list) and len(r) == 2 and all(_num(x) and x >= 0 for x in r)
        if unit == "frames":
            ok = ok and all(isinstance(x, int) for x in r)
        if not ok or r[0] >= r[1]:
            raise bad(f"{key}.{unit}", f"must be [start, end] with 0 <= start < end"
                      f"{' (integers)' if unit == 'frames' else ''}")
        instr = s.get("instruction")
        if instr is not None and not isinstance(instr, str):
            raise bad(f"{key}.instruction", "must be a string")
        sc.segments.append({unit: [r[0], r[1]], "instruction": instr})
    unknown = set(d) - {"K", "fx", "fy", "cx", "cy", "dist", "fps", "instruction", "segments", "depth_K",
                        "color_from_depth"}
    if unknown:
        log.warning("%s: ignoring unknown sidecar keys %s", path, sorted(unknown))
    return sc


def _matrix(v: Any, n: int) -> np.ndarray | None:
    ok = isinstance(v, list) and len(v) == n and all(
        isinstance(r, list) and len(r) == n and all(_num(x) for x in r) for r in v)
    return np.array(v, dtype=np.float64) if ok else None


def _parse_depth_camera(d: dict, sc: Sidecar, bad) -> None:
    if ("depth_K" in d) != ("color_from_depth" in d):
        raise bad("depth_K" if "depth_K" not in d else "color_from_depth",
                  "is missing: depth_K and color_from_depth are given together")
    if "depth_K" not in d:
        return
    K = _matrix(d["depth_K"], 3)
    if K is None or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise bad("depth_K", "must be a 3x3 list of numbers with positive focal lengths")
    T = _matrix(d["color_from_depth"], 4)
    if T is None or not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-3):
        raise bad("color_from_depth", "must be a 4x4 rigid transform (rotation, translation in metres, "
                  "last row 0 0 0 1)")
    sc.depth_K, sc.color_from_depth = K, T


def apply_sidecar(info: SourceInfo, sc: Sidecar) -> None:
    """Merge a parsed sidecar into ``info`` in place (sidecar wins)."""
    info.extra["sidecar"] = str(sc.path)
    if sc.fps is not None:
        if not info.extra.get("fps_assumed") and abs(sc.fps - info.fps) > 1e-6:
            log.info("%s: sidecar fps %.4g overrides %.4g", info.path, sc.fps, info.fps)
        info.fps = sc.fps
        info.extra["fps_assumed"] = False
    if sc.K is not None:
        if info.K is not None and not np.allclose(info.K, sc.K):
            log.info("%s: sidecar K overrides the recording's K %s", info.path,
                     np.round(info.K, 3).tolist())
        info.K = sc.K
        info.extra["K_source"] = "sidecar"
    if sc.dist is not None:
        info.dist = sc.dist
    if sc.depth_K is not None:
        info.extra["depth_K"] = sc.depth_K.tolist()
        info.extra["color_from_depth"] = sc.color_from_depth.tolist()
    if sc.instruction is not None:
        info.instruction = sc.instruction
    if sc.segments:
        info.segments = [_to_segment(s, info) for s in sc.segments]


def _to_segment(s: dict[str, Any], info: SourceInfo) -> Segment:
    if "frames" in s:
        start, end = s["frames"]
    else:
        a, b = s["seconds"]
        start, end = round(a * info.fps), round(b * info.fps)
        if end <= start:  # a very short span still covers at least one frame
            end = start + 1
    if info.n_frames is not None and end > info.n_frames:
        log.warning("%s: sidecar segment [%d, %d) runs past the last frame (%d frames)",
                    info.path, start, end, info.n_frames)
    return Segment(start=int(start), end=int(end), instruction=s.get("instruction"))
