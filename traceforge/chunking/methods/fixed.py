"""Fixed windows (``chunk.method = "fixed"``): ``[i*stride, i*stride + window)``."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from itertools import count
from typing import Any

from ...registry import CHUNKERS


@CHUNKERS.register("fixed")
class FixedWindows:
    """Windows of chunk.window frames every chunk.stride frames."""

    def __init__(self, cfg):
        self.cfg = cfg

    def plan(self, info, first_pass: Callable[[], Iterable] | None = None) -> tuple[Iterable, dict[str, Any]]:
        return fixed_windows(self.cfg.chunk, info.instruction), {"method": "fixed"}


def fixed_windows(cfg, video_instruction: str | None = None) -> Iterator:
    """Endless windows (a :class:`~traceforge.config.ChunkConfig`'s); the clip assembler truncates the last."""
    from ...types import Chunk

    stride = cfg.stride or cfg.window
    texts = [video_instruction] if video_instruction else []
    for i in count():
        yield Chunk(index=i, start=i * stride, end=i * stride + cfg.window, instructions=list(texts))
