"""The camera backend interface and the choice between backends."""

from __future__ import annotations

from typing import ClassVar, Protocol

import numpy as np

from ..config import Config
from ..registry import CAMERAS
from ..types import Cameras, Clip, SourceInfo, Tracks


class CameraBackend(Protocol):
    """Estimates depth and ``cam_from_ref`` poses for one clip.

    The tracks passed in are the pipeline's grid tracks (re-anchored on the reference frame), so a
    backend may use them as correspondences.
    """

    name: ClassVar[str]

    def __init__(self, cfg: Config) -> None: ...

    @classmethod
    def unsuitable(cls, info: SourceInfo, cfg: Config) -> str | None:
        """Why this backend cannot run on this input (None when it can)."""
        ...

    def estimate(self, clip: Clip, tracks: Tracks, K: np.ndarray | None) -> Cameras:
        """Depth and poses for ``clip``; ``Cameras(ok=False, reason=...)`` when not reliable."""
        ...


def pick_camera(cfg: Config, info: SourceInfo) -> tuple[CameraBackend | None, str | None]:
    """The backend for this input, or ``(None, reason)`` when no backend can give 3D.

    "auto" tries registered backends by priority and takes the first that suits the input;
    "none" asks for 2D traces only.
    """
    if cfg.pose == "none":
        return None, "2D only was asked for (pose: none)"
    if cfg.pose != "auto":
        entry = CAMERAS.get(cfg.pose)
        why = entry.cls.unsuitable(info, cfg)
        if why:
            return None, f"pose backend '{cfg.pose}': {why}"
        return CAMERAS.create(cfg.pose, cfg), None
    reasons = []
    for entry in CAMERAS.auto_order():
        why = entry.cls.unsuitable(info, cfg)
        if why is None:
            return entry.cls(cfg), None
        reasons.append(f"{entry.name}: {why}")
    return None, "no camera backend suits this input (" + "; ".join(reasons) + ")"
