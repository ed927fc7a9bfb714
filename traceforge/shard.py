"""``--shard I/N``: the I-th of N stable shards of a batch's inputs, for job arrays (Slurm, plain loops).

An input belongs to shard ``int(sha256(video_id)[:16], 16) % N``. Shards are 0-based, so
``sbatch --array=0-(N-1)`` passes ``--shard $SLURM_ARRAY_TASK_ID/N``.

Why the hash of the video id and not the sorted position:

* the video id is what the output is keyed by (``OUT/<video_id>``), and ids are assigned over the
  whole discovered list before sharding, so every shard sees the same ids and two shards never
  write the same folder;
* a position moves every input after an added or removed one to another shard, so a rerun over a
  grown corpus would hand done inputs to other shards; a hash keeps each input in its shard
  (only a new name collision, which renames ``x`` to ``x_2``, moves that one input);
* sha256, not Python's ``hash()``: that one is salted per process, and shards run in different processes.

Shard sizes are balanced statistically (within a few per cent for a few hundred inputs a shard),
not exactly.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

_SPEC = re.compile(r"\s*(\d+)\s*/\s*(\d+)\s*")


@dataclass(frozen=True)
class Shard:
    index: int
    count: int

    def __post_init__(self):
        if self.count < 1 or not 0 <= self.index < self.count:
            raise ValueError(f"--shard {self.index}/{self.count}: needs 0 <= I < N (shards are 0-based)")

    def owns(self, video_id: str) -> bool:
        return shard_of(video_id, self.count) == self.index

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def shard_of(video_id: str, count: int) -> int:
    """The shard (0..count-1) a video id belongs to."""
    return int(hashlib.sha256(video_id.encode()).hexdigest()[:16], 16) % count


def parse_shard(spec: str) -> Shard:
    """``"I/N"`` -> :class:`Shard`; a ``ValueError`` with one line saying what is wrong."""
    m = _SPEC.fullmatch(spec or "")
    if not m:
        raise ValueError(f"--shard {spec!r}: expected I/N, e.g. 0/4 (the first of 4 shards)")
    return Shard(int(m.group(1)), int(m.group(2)))
