"""Expand the paths given to ``traceforge process`` into input items.

An input item is whatever a registered reader (:mod:`traceforge.io.readers`) takes: a file with one of
the readers' extensions (video, .mcap), a folder a reader claims whole (a TUM RGB-D folder, not
descended into), or a folder a reader claims as a leaf (an image folder with no inputs below it). Directories are walked recursively; files found there that are not inputs
(sidecar .json, .txt, ...) and hidden entries are skipped. A path given explicitly is always
returned, whatever it is, so the pipeline can report it as failed with a reason.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from traceforge.io.readers import file_exts, readers

log = logging.getLogger(__name__)


def _claims(folder: Path, how: str) -> bool:
    return any(r.folder == how and r.detect(folder) for r in readers())


def _walk(folder: Path, seen: set[str]) -> list[Path]:
    """Inputs at or below ``folder``."""
    key = os.path.realpath(folder)
    if key in seen:  # symlink loop, or a folder reached twice
        return []
    seen.add(key)
    if _claims(folder, "whole"):  # e.g. a TUM folder: an input in its own right, not descended into
        return [folder]
    try:
        entries = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
    except OSError as e:
        log.warning("%s: cannot list folder (%s)", folder, e)
        return []
    found: list[Path] = []
    for p in entries:
        if p.is_dir():
            found += _walk(p, seen)
    if not found and _claims(folder, "leaf"):  # e.g. an image folder with no inputs below it
        return [folder]
    exts = file_exts()
    found += [p for p in entries if p.is_file() and p.suffix.lower() in exts]
    return found


def discover(paths: list[Path]) -> list[Path]:
    """Input items for ``paths``: sorted, deterministic, each once (compared by real path)."""
    out: dict[str, Path] = {}
    for raw in paths:
        p = Path(raw)
        items = _walk(p, set()) if p.is_dir() else [p]
        if p.is_dir() and not items:
            log.warning("%s: no inputs found in this folder", p)
        for item in items:
            out.setdefault(os.path.realpath(item), item)
    return sorted(out.values(), key=lambda q: str(q))
