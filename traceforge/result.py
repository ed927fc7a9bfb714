"""What a batch says about one input, and the manifest of a failed one (shared by every way of running
a batch: :mod:`traceforge.batch`, :mod:`traceforge.remote`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .config import VERSION, Config, to_dict
from .store import VideoWriter


@dataclass
class InputResult:
    path: str
    video_id: str
    status: str  # "done", "failed", "skipped" (done in an earlier run)
    n_chunks: int = 0
    n_3d: int = 0  # triplets
    n_2d: int = 0  # triplets
    reason: str | None = None
    seconds: float = 0.0
    n_triplets: int = 0

    @property
    def ok(self) -> bool:
        return self.status in ("done", "skipped")


def publish_failed(out: Path, video_id: str, source: str, reason: str, cfg: Config) -> None:
    """The manifest of a failed input."""
    VideoWriter(out, video_id).publish({"video_id": video_id, "source": source, "status": "failed", "reason": reason,
                                        "n_chunks": 0, "config": to_dict(cfg), "version": VERSION})
