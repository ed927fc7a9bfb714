"""The storage contract in code: names, keys and typed models of what is written (version 3).

Light on purpose: it imports neither numpy nor cv2, so the API process validates with the same models
the pipeline writes through. See README.md's "Storage contract" section. The job options a service
upload accepts are in :mod:`traceforge.schema_options` (equally light); the sidecar models below are
the one definition of what a sidecar may say, used by :mod:`traceforge.io.sidecar` for a user's file
and by the job options for an upload.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, Strict, StrictInt, StrictStr, field_validator, model_validator

# 3: a chunk's raw arrays are stored once, in its first triplet's chunk_raw.npz, and each triplet's
# JSON says where its rows are (``raw``); 2 had a raw.npz per triplet (still read: traceforge.rawfile).
CONTRACT_VERSION = 3
MANIFEST = "manifest.json"
MAX_ID_LEN = 64
# Every triplet has these files (depth.png only where there is depth).
TRIPLET_FILES = ("rgb.jpg", "trace.npy", "valid.npy", "json")
# The first triplet of every chunk also has these (the chunk's, shared by its triplets).
CHUNK_RAW = "chunk_raw.npz"
CHUNK_FILES = (CHUNK_RAW,)
# Chunk-level extras (start.jpg, mid.jpg, end.jpg, previews) are fields of the chunk's first triplet,
# so a WebDataset reader groups them with it and they never form a sample of their own.


def sanitize_id(stem: str) -> str:
    """``video_id``: every character outside ``[A-Za-z0-9_-]`` replaced by ``_``, at most 64 characters."""
    return (re.sub(r"[^A-Za-z0-9_-]", "_", stem) or "_")[:MAX_ID_LEN]


def triplet_key(video_id: str, k: int, f: int) -> str:
    """Chunk k's triplet with reference frame f (source index): ``<video_id>-<k:04d>-<f:06d>``."""
    return f"{video_id}-{k:04d}-{f:06d}"


def read_manifest(folder: Path) -> dict | None:
    """``folder/manifest.json`` as a dict, or None when absent or unreadable."""
    try:
        return json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError):
        return None


class _Open(BaseModel):
    """Known fields typed; other fields kept (backends add quality and instruction details)."""

    model_config = ConfigDict(extra="allow")


class Instruction(_Open):
    style: str
    text: str


class DepthInfo(_Open):
    source: Optional[str] = None
    unit: Literal["mm"] = "mm"


Rows = Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]


class RawSlice(BaseModel):
    """Where a triplet's raw arrays are (contract v3): rows ``[a, b)`` of ``file`` (in the video's folder),
    and ``rows_3d`` of its ``uvz_ref``/``cam_from_ref`` (None: the 2D ones, rebuilt from uv and vis)."""

    file: str = Field(pattern=r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_]+)+$")
    rows: Rows
    rows_3d: Optional[Rows] = None


class TripletMeta(_Open):
    """``<key>.json`` of one triplet."""

    video_id: str
    source: str
    chunk: int = Field(ge=0)
    query: int = Field(ge=0, description="index of the query frame among the chunk's")
    frames: list[int] = Field(min_length=2, max_length=2, description="[f, e): the trace's source frames")
    ref_frame: int = Field(ge=0)
    chunk_frames: list[int] = Field(min_length=2, max_length=2, description="[s, e) of the chunk")
    fps: float
    image_size: list[int] = Field(min_length=2, max_length=2)
    K: Optional[list[list[float]]] = None
    mode: Literal["3d", "2d"]
    scale: Optional[Literal["metric", "relative"]] = None
    depth: Optional[DepthInfo] = None
    pose: dict[str, Any]
    tracker: str
    grid: list[int]
    steps: int
    retime: dict[str, Any]
    instructions: list[Instruction]
    quality: dict[str, Any]
    reason: Optional[str] = None
    version: str
    contract: int = CONTRACT_VERSION
    raw: Optional[RawSlice] = Field(None, description="contract v3; v2 had <key>.raw.npz")


class TripletEntry(BaseModel):
    """One triplet in the manifest."""

    key: str
    chunk: int
    ref_frame: int
    frames: list[int]
    mode: Literal["3d", "2d"]
    reason: Optional[str] = None


class ChunkEntry(BaseModel):
    """One chunk in the manifest: its frames and its triplets' keys (the first one carries the extras)."""

    chunk: int
    frames: list[int]
    mode: Literal["3d", "2d"] = Field(description="its first triplet's mode")
    reason: Optional[str] = None
    triplets: list[str]


class Manifest(_Open):
    """``manifest.json``: written last; a folder with one is complete."""

    video_id: str
    source: str
    status: Literal["done", "failed"]
    reason: Optional[str] = None
    n_chunks: int = 0
    n_triplets: int = 0
    n_3d: int = Field(0, description="3D triplets")
    n_2d: int = Field(0, description="2D triplets")
    chunks: list[ChunkEntry] = []
    triplets: list[TripletEntry] = []
    contract: int = CONTRACT_VERSION
    version: str


# --- Sidecar: what a person knows about an input (a user's <stem>.json, or an upload's options) ---
# Numbers are strict (no "3" strings, no booleans) and finite, as a sidecar file was always read.
Num = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Matrix3 = Annotated[list[Annotated[list[Num], Field(min_length=3, max_length=3)]], Field(min_length=3, max_length=3)]
Matrix4 = Annotated[list[Annotated[list[Num], Field(min_length=4, max_length=4)]], Field(min_length=4, max_length=4)]
DIST_LENGTHS = (4, 5, 8, 12, 14)  # OpenCV's distortion models
# A realistic frame rate: a tiny one overflows frame durations downstream (the GIF preview's), a huge one is a typo.
FPS_MIN, FPS_MAX = 0.1, 1000.0
Fps = Annotated[Num, Field(ge=FPS_MIN, le=FPS_MAX)]


class FieldProblem(ValueError):
    """A check across fields, naming the field at fault (a sidecar's error names its key)."""

    def __init__(self, field: str, what: str):
        self.field, self.what = field, what
        super().__init__(f"'{field}' {what}")


def _check_K(K: list[list[float]], name: str) -> None:
    if not (K[0][0] > 0 and K[1][1] > 0):
        raise FieldProblem(name, "needs positive focal lengths")


def check_depth_camera(K: list[list[float]] | None, T: list[list[float]] | None, names: tuple[str, str]) -> None:
    """A separate depth camera: its intrinsics and ``color_from_depth`` (rigid, metres) come together."""
    if (K is None) != (T is None):
        raise FieldProblem(names[1] if T is None else names[0],
                           f"is missing: {names[0]} and {names[1]} are given together")
    if K is None:
        return
    _check_K(K, names[0])
    R = [r[:3] for r in T[:3]]
    # numpy stays out of the API process: R R^T = I checked by hand
    ortho = all(abs(sum(R[i][k] * R[j][k] for k in range(3)) - (i == j)) < 1e-3 for i in range(3) for j in range(3))
    if not ortho or any(abs(a - b) > 1e-9 for a, b in zip(T[3], (0, 0, 0, 1))):
        raise FieldProblem(names[1], "must be a 4x4 rigid transform (rotation, translation in metres, last row 0 0 0 1)")


class IntrinsicsFields(BaseModel):
    """Pinhole intrinsics: ``K`` (3x3) or ``fx, fy, cx, cy`` (given together); optional OpenCV ``dist``."""

    K: Optional[Matrix3] = None
    fx: Optional[Num] = None
    fy: Optional[Num] = None
    cx: Optional[Num] = None
    cy: Optional[Num] = None
    dist: Optional[list[Num]] = None

    @field_validator("dist")
    @classmethod
    def _dist(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(v) not in DIST_LENGTHS:
            raise ValueError("must be a list of 4, 5, 8, 12 or 14 numbers (OpenCV order)")
        return v

    @model_validator(mode="after")
    def _pinhole(self):
        four = {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        if self.K is not None:
            _check_K(self.K, "K")
        elif any(v is not None for v in four.values()):
            missing = [k for k, v in four.items() if v is None]
            if missing:
                raise FieldProblem(missing[0], "must be a number (fx, fy, cx, cy are given together)")
            if not (self.fx > 0 and self.fy > 0):
                raise FieldProblem("fx" if self.fx <= 0 else "fy", "must be a positive focal length")
        return self

    def K_matrix(self) -> list[list[float]] | None:
        """The 3x3 intrinsics (``K`` wins over ``fx, fy, cx, cy``), or None."""
        if self.K is not None:
            return self.K
        if self.fx is None:
            return None
        return [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]


class Segment(BaseModel):
    """One chunk given by the user: half-open ``frames`` [start, end) or ``seconds`` [a, b]."""

    model_config = ConfigDict(extra="forbid")

    frames: Optional[Annotated[list[StrictInt], Field(min_length=2, max_length=2)]] = None
    seconds: Optional[Annotated[list[Num], Field(min_length=2, max_length=2)]] = None
    instruction: Optional[StrictStr] = Field(None, max_length=10_000)

    @field_validator("frames", "seconds")
    @classmethod
    def _range(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and not (0 <= v[0] < v[1]):
            raise ValueError("must be [start, end] with 0 <= start < end")
        return v

    @model_validator(mode="after")
    def _one(self) -> "Segment":
        if (self.frames is None) == (self.seconds is None):
            raise ValueError("must be an object with exactly one of 'frames' or 'seconds'")
        return self


class SidecarFile(IntrinsicsFields):
    """A sidecar JSON file (README.md's "Sidecar"); unknown keys are kept (and reported) rather than refused."""

    model_config = ConfigDict(extra="allow")

    fps: Optional[Fps] = None
    depth_K: Optional[Matrix3] = None
    color_from_depth: Optional[Matrix4] = None
    instruction: Optional[StrictStr] = None
    segments: list[Segment] = []

    @model_validator(mode="after")
    def _depth(self) -> "SidecarFile":
        check_depth_camera(self.depth_K, self.color_from_depth, ("depth_K", "color_from_depth"))
        return self
