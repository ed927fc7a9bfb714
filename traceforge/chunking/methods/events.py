"""Motion events (``chunk.method = "events"``, the default); the analysis is :mod:`traceforge.chunking.events`."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from ...registry import CHUNKERS


@CHUNKERS.register("events")
class EventChunker:
    """Cuts where something moves on its own (camera motion alone does not count); a first, cheap pass."""

    def __init__(self, cfg):
        self.cfg = cfg

    def plan(self, info, first_pass: Callable[[], Iterable] | None = None) -> tuple[Iterable, dict[str, Any]]:
        from ..events import event_chunks

        if first_pass is None:
            raise ValueError("event chunking needs a first pass over the frames")
        plan = event_chunks(first_pass(), info.fps, self.cfg.events, self.cfg.chunk, info.instruction)
        return plan.chunks, plan.summary()
