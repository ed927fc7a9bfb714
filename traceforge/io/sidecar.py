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
recording's (logged). The rules are :class:`traceforge.schema.SidecarFile`'s, the same models that
check an upload's job options. ``depth_K`` and ``color_from_depth`` come together; with them the depth is
mapped into the colour camera (:mod:`traceforge.io.register`) instead of being taken as registered.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from traceforge.io.errors import InputError
from traceforge.schema import FieldProblem, SidecarFile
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


def _where(loc: tuple, element: bool = False) -> str:
    """A pydantic error location as the sidecar key it names: ``segments[0].frames``."""
    loc = list(loc)
    while element and loc and isinstance(loc[-1], int):  # an element of a list or matrix: name the list
        loc.pop()
    return "".join(f"[{x}]" if isinstance(x, int) else (f".{x}" if i else str(x)) for i, x in enumerate(loc))


def _problem(err: dict) -> str:
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, FieldProblem):
        where = _where(err["loc"])
        return f"sidecar field '{where + '.' if where else ''}{cause.field}' {cause.what}"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] != "value_error":  # pydantic's own wording ("Input should be ...")
        msg = "is invalid: " + msg[:1].lower() + msg[1:]
        return f"sidecar field '{_where(err['loc'], element=True)}' {msg}"
    return f"sidecar field '{_where(err['loc'])}' {msg}"


def parse_sidecar(path: Path) -> Sidecar:
    """Read and validate a sidecar (:class:`traceforge.schema.SidecarFile`); InputError naming the file and
    the field when it is wrong."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"sidecar cannot be read ({e})") from e
    except json.JSONDecodeError as e:
        raise InputError(path, f"sidecar is not valid JSON ({e})") from e
    if not isinstance(d, dict):
        raise InputError(path, "sidecar must be a JSON object")
    try:
        m = SidecarFile.model_validate(d)
    except ValidationError as e:
        raise InputError(path, _problem(e.errors()[0])) from None
    if m.model_extra:
        log.warning("%s: ignoring unknown sidecar keys %s", path, sorted(m.model_extra))
    K = m.K_matrix()
    return Sidecar(
        path=Path(path), K=None if K is None else np.array(K, np.float64),
        dist=None if m.dist is None else np.array(m.dist, np.float64),
        fps=m.fps, instruction=m.instruction,
        segments=[{"frames" if s.frames is not None else "seconds": list(s.frames or s.seconds),
                   "instruction": s.instruction} for s in m.segments],
        depth_K=None if m.depth_K is None else np.array(m.depth_K, np.float64),
        color_from_depth=None if m.color_from_depth is None else np.array(m.color_from_depth, np.float64))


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
