"""Input readers for ``traceforge process``: videos, image folders, TUM RGB-D folders, ROS 2 MCAP.

:func:`open_source` picks a reader by asking each registered reader's ``detect(path)`` in turn
(:mod:`traceforge.io.readers`; a reader is one module that registers itself),
applies the sidecar JSON (:mod:`traceforge.io.sidecar`), maps depth from a separate depth camera
into the colour camera when the sidecar describes one (:mod:`traceforge.io.register`), and, when
the camera has lens distortion, wraps the source so frames come out undistorted (pinhole; see
:class:`~traceforge.io.base.UndistortedSource`). Readers stream: ``frames()`` is a generator.

Heavy decoders (PyAV, mcap) are imported only when a file of that kind is opened.
"""

from __future__ import annotations

import logging
from pathlib import Path

from traceforge.io.base import Source, UndistortedSource, has_distortion
from traceforge.io.discover import discover
from traceforge.io.errors import InputError
from traceforge.io.readers import Reader, expected, readers
from traceforge.io.register import RegisteredDepthSource
from traceforge.io.sidecar import apply_sidecar, find_sidecar, parse_sidecar

log = logging.getLogger(__name__)

MIN_FRAME_SIDE = 24
"""Smaller frames cannot be tracked (the dense flow runs at half the resolution, and OpenCV's DIS needs
12 pixels there); they are refused at open, as bad input, never retried as a tracker error."""

__all__ = ["InputError", "Reader", "Source", "detect_kind", "discover", "open_source", "readers"]


def _reader_for(path: Path) -> Reader | None:
    return next((r for r in readers() if r.detect(Path(path))), None)


def detect_kind(path: Path) -> str | None:
    """The kind of input at ``path`` ("tum", "images", "video", "mcap", ...) or None."""
    r = _reader_for(path)
    return r.kind if r else None


def open_source(path: Path, color_topic: str | None = None,
                depth_topic: str | None = None) -> Source:
    """Open one input. Raises :class:`InputError` (naming the file) for anything unreadable.

    ``color_topic``/``depth_topic`` choose MCAP topics and are ignored by the other readers.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file or folder")
    reader = _reader_for(path)
    if reader is None:
        what = "folder" if path.is_dir() else "file"
        raise InputError(path, f"not a supported input {what} (expected {expected()})")
    kind = reader.kind
    src = reader.open(path, color_topic=color_topic, depth_topic=depth_topic)
    try:
        w, h = src.info.width, src.info.height
        if 0 < w < MIN_FRAME_SIDE or 0 < h < MIN_FRAME_SIDE:  # the tracker's windows and pyramids need room
            raise InputError(path, f"frame too small ({w}x{h}; needs at least {MIN_FRAME_SIDE}x{MIN_FRAME_SIDE})")
        sc_path = find_sidecar(path)
        if sc_path is not None:
            apply_sidecar(src.info, parse_sidecar(sc_path))
        if "depth_K" in src.info.extra and src.info.has_depth:
            if src.info.K is None:
                raise InputError(path, "the sidecar gives a depth camera (depth_K) but the colour camera has "
                                       "no intrinsics: add K to the sidecar")
            src = RegisteredDepthSource(src)
        if has_distortion(src.info.dist):
            if src.info.K is None:
                log.warning("%s: distortion given but no K; frames are left as recorded", path)
            else:
                src = UndistortedSource(src)
    except BaseException:
        src.close()
        raise
    log.info("%s: %s %dx%d @ %.3g fps, %s frames%s", path, kind, src.info.width,
             src.info.height, src.info.fps, src.info.n_frames or "?",
             ", with depth" if src.info.has_depth else "")
    return src
