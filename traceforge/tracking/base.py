"""The tracker interface."""

from __future__ import annotations

from typing import ClassVar, Protocol

import numpy as np

from ..config import Config
from ..registry import TRACKERS
from ..types import Clip, Tracks


class Tracker(Protocol):
    """Tracks query points through the clip, each from its own query frame."""

    name: ClassVar[str]

    def __init__(self, cfg: Config) -> None: ...

    def track(self, clip: Clip, queries: np.ndarray) -> Tracks:
        """``queries`` (N, 2) pixels in frame 0, or (N, 3) rows ``(t, u, v)``: point i is given in frame
        ``t_i`` of the clip -> :class:`Tracks` with ``uv`` (T, N, 2), ``vis`` (T, N) and ``conf`` (T, N)
        in [0, 1] (0 where not visible) over the whole clip.

        ``uv[t_i, i]`` equals the query and ``vis[t_i, i]`` is True; before ``t_i`` a point has uv NaN
        and vis False; a point that is out of view or occluded has ``vis`` False (its ``uv`` may be NaN
        there). The pipeline makes one call per chunk with the grids of all its query frames stacked,
        so grids of several start frames share the clip's cached per-frame work.
        """
        ...


def pick_tracker(cfg: Config) -> Tracker:
    """The configured tracker; "auto" takes the first available one by priority."""
    name = cfg.tracker
    if name == "auto":
        order = TRACKERS.auto_order()
        name = order[0].name
    return TRACKERS.create(name, cfg)
