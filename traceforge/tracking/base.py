"""The tracker interface."""

from __future__ import annotations

from typing import ClassVar, Protocol

import numpy as np

from ..config import Config
from ..registry import TRACKERS
from ..types import Clip, Tracks


class Tracker(Protocol):
    """Tracks query points of the clip's first (reference) frame through the clip."""

    name: ClassVar[str]

    def __init__(self, cfg: Config) -> None: ...

    def track(self, clip: Clip, queries: np.ndarray) -> Tracks:
        """``queries`` (N, 2) pixels in frame 0 -> :class:`Tracks` with ``uv`` (T, N, 2), ``vis`` (T, N)
        and ``conf`` (T, N) in [0, 1] (0 where not visible).

        Row 0 of ``uv`` equals ``queries``; a point that is out of view or occluded has ``vis`` False
        (its ``uv`` may be NaN there). ``flowlk`` also takes (N, 3) rows ``(t, u, v)``: point k starts
        at frame t (row t equals its query; NaN and not visible before), and grids of several start
        frames share the clip's cached per-frame work.
        """
        ...


def pick_tracker(cfg: Config) -> Tracker:
    """The configured tracker; "auto" takes the first available one by priority."""
    name = cfg.tracker
    if name == "auto":
        order = TRACKERS.auto_order()
        name = order[0].name
    return TRACKERS.create(name, cfg)
