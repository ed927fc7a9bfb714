"""The storage contract in code: names, keys and typed models of what is written (version 2).

Light on purpose: it imports neither numpy nor cv2, so the API process validates with the same models
the pipeline writes through. See README.md's "Storage contract" section. The job options a service
upload accepts are in :mod:`traceforge.schema_options` (equally light).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field

CONTRACT_VERSION = 2
MANIFEST = "manifest.json"
MAX_ID_LEN = 64
# Every triplet has these files (depth.png only where there is depth).
TRIPLET_FILES = ("rgb.jpg", "trace.npy", "valid.npy", "raw.npz", "json")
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
