"""Keeping a long batch's memory where its chunks need it.

A chunk's tracking and pose estimation allocate and free hundreds of megabytes of short-lived arrays
(patch mosaics, flow fields, stacked frames). glibc's allocator keeps much of what is freed in its
heap instead of handing it back, so a process's resident size grew by about 600 MB a 720p chunk
(03_blocks.mp4: 1.26, 1.82, 2.40 GB over its three chunks) although what was alive between chunks
stayed near 1 GB. :func:`release_freed` gives it back after each chunk; elsewhere (macOS, musl) it
does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os

log = logging.getLogger(__name__)
_trim = None
PREFETCH_BYTES = 64 << 20  # decoded frames queued ahead of the pipeline, at most (io.prefetch)


def _libc_trim():
    global _trim
    if _trim is None:
        try:
            _trim = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _trim = False
    return _trim


def release_freed() -> None:
    """Collect unreachable objects and hand the allocator's free memory back to the system. The
    collection is needed: a tracker's frame store and its clip refer to each other, and without it
    03_blocks.mp4's last chunk peaked at 1.5 GB instead of 1.2."""
    gc.collect()
    trim = _libc_trim()
    if trim:
        trim(0)


def prefetch_depth(width: int, height: int, planes: int = 3) -> int:
    """Frames to decode ahead for frames of this size: :data:`PREFETCH_BYTES` worth, 4 to 64 (64
    720p frames were 177 MB)."""
    return int(min(64, max(4, PREFETCH_BYTES // max(1, width * height * planes))))


def usable_cpus() -> int:
    """CPUs this process may use: its affinity mask, within a cgroup's CPU quota (a container limited
    to 2 of 16 CPUs sees 16 in ``os.cpu_count``)."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        with open("/sys/fs/cgroup/cpu.max") as f:
            quota, period = f.read().split()[:2]
        if quota != "max":
            n = min(n, max(1, int(int(quota) // int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


def available_bytes() -> int | None:
    """Memory the system can give without swapping (``MemAvailable``), within a cgroup's limit;
    None where neither is known."""
    out = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    out = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError):
        pass
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            used = int(f.read().strip())
        if limit != "max":
            free = max(0, int(limit) - used)
            out = free if out is None else min(out, free)
    except (OSError, ValueError):
        pass
    return out
