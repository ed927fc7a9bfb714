"""Chunks from given segments (a sidecar's, or a job's options): they win over every chunker."""

from __future__ import annotations

from ..types import Chunk, Segment


def from_segments(segments: list[Segment], video_instruction: str | None = None) -> list[Chunk]:
    """One chunk per given segment (sorted by start), human instructions kept verbatim."""
    out = []
    for i, s in enumerate(sorted(segments, key=lambda s: (s.start, s.end))):
        texts = [t for t in (s.instruction, video_instruction) if t]
        out.append(Chunk(index=i, start=s.start, end=s.end, instructions=texts, origin="sidecar"))
    return out
