"""Video files (.mp4 .mov .mkv .webm .avi), decoded as a stream with PyAV.

Damaged files: a file that cannot be opened, is empty, or has no video stream raises
:class:`InputError` at open. A file that opens but breaks while decoding (typically a recording
cut short) is read as far as it goes: if not a single frame decodes, ``frames()`` raises
:class:`InputError`; otherwise iteration stops cleanly after the last good frame, the reason is put
in ``info.extra['decode_error']`` and a warning is logged. We keep the good prefix rather than
failing the whole input because a truncated recording is common and its start is still valid data.
Decoding fewer frames than the container promises (``info.n_frames``) is treated the same way:
FFmpeg often reaches the cut without raising anything.

When PyAV is not importable, OpenCV's ``cv2.VideoCapture`` is used instead (same behaviour, less
precise timestamps).

No undistortion happens here; :func:`traceforge.io.open_source` wraps the source when a sidecar
gives distortion coefficients.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from traceforge.io.base import BaseSource
from traceforge.io.errors import InputError
from traceforge.io.readers import Reader, register
from traceforge.types import Frame, SourceInfo

log = logging.getLogger(__name__)

VIDEO_EXTS = frozenset({".mp4", ".mov", ".mkv", ".webm", ".avi"})
DEFAULT_FPS = 30.0


def detect(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_EXTS


def open_video(path: Path) -> BaseSource:
    """Open a video with PyAV, or with OpenCV when PyAV is missing."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    try:
        import av  # noqa: F401  (lazy: keep `import traceforge` light)
    except ImportError:
        log.info("PyAV not importable; reading %s with cv2.VideoCapture", path)
        return CvVideoSource(path)
    return AvVideoSource(path)


CONTAINER_SLACK = 2
"""Frames a container may list beyond those that decode without anything being lost: with B-frames,
containers often count one or two frames the decoder never outputs."""


def _short_failure(source: BaseSource, n: int, err: str, listed: bool = False) -> None:
    """Record that decoding stopped before the end, after ``n`` good frames; ``listed``: only fewer
    frames than the container lists (no decoder error)."""
    if n == 0:
        raise InputError(source.info.path, f"no frame could be decoded ({err})")
    source.info.extra["n_decoded"] = n
    if listed and source.info.n_frames - n <= CONTAINER_SLACK:
        log.debug("%s: decoded %d of the %d frames the container lists", source.info.path, n, source.info.n_frames)
        return
    msg = f"decoding stopped after {n} frames: {err}"
    if source.info.extra.get("decode_error") == msg:  # a later pass over the same file: said already
        return
    source.info.extra["decode_error"] = msg
    log.warning("%s: %s; keeping the %d good frames", source.info.path, msg, n)


class AvVideoSource(BaseSource):
    """PyAV reader. ``Frame.time`` is the presentation time minus the first frame's."""

    def __init__(self, path: Path):
        import av

        self._open: list = []  # containers of live frames() generators, closed by close()
        try:
            container = av.open(str(path))
        except av.error.FFmpegError as e:
            raise InputError(path, f"not a video (FFmpeg cannot read it: {_av_reason(e)})") from e
        try:
            if not container.streams.video:
                raise InputError(path, "not a video (no video stream found)")
            stream = container.streams.video[0]
            extra: dict = {"codec": stream.codec_context.name, "reader": "pyav"}
            fps = float(stream.average_rate) if stream.average_rate else 0.0
            if fps <= 0:
                guess = stream.guessed_rate
                fps = float(guess) if guess else DEFAULT_FPS
                extra["fps_assumed"] = not guess
            self.info = SourceInfo(
                path=path, kind="video", fps=fps,
                width=int(stream.codec_context.width), height=int(stream.codec_context.height),
                n_frames=int(stream.frames) or None, extra=extra,
            )
        finally:
            container.close()

    def frames(self) -> Iterator[Frame]:
        import av

        # A fresh container per call: frames() can be iterated again from the start.
        container = av.open(str(self.info.path))
        self._open.append(container)
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # frame threads: several times faster on long H.264 clips
        n, t0 = 0, None
        try:
            for vf in container.decode(stream):
                t = vf.time if vf.time is not None else n / self.info.fps
                t0 = t if t0 is None else t0
                yield Frame(index=n, time=float(t - t0), rgb=vf.to_ndarray(format="rgb24"))
                n += 1
        except av.error.FFmpegError as e:
            _short_failure(self, n, _av_reason(e))
            return
        finally:
            container.close()
            if container in self._open:
                self._open.remove(container)
        if n == 0:
            raise InputError(self.info.path, "no frame could be decoded (file truncated?)")
        if self.info.n_frames and n < self.info.n_frames:
            _short_failure(self, n, f"the container lists {self.info.n_frames} frames "
                                    "(file truncated?)", listed=True)

    def close(self) -> None:
        for c in self._open:
            c.close()
        self._open.clear()


def _av_reason(e: Exception) -> str:
    # FFmpegError messages end with the file name, which InputError already names.
    return getattr(e, "strerror", None) or str(e)


class CvVideoSource(BaseSource):
    """OpenCV fallback. Times are ``CAP_PROP_POS_MSEC`` when available, else index / fps."""

    def __init__(self, path: Path):
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(path, "not a readable video (OpenCV could not open it)")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if w <= 0 or h <= 0:
            cap.release()
            raise InputError(path, "not a video (no video stream found)")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        extra: dict = {"reader": "opencv"}
        if not np.isfinite(fps) or fps <= 0:
            fps, extra["fps_assumed"] = DEFAULT_FPS, True
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        cap.release()
        self.info = SourceInfo(path=path, kind="video", fps=fps, width=w, height=h,
                               n_frames=n if n > 0 else None, extra=extra)

    def frames(self) -> Iterator[Frame]:
        cap = cv2.VideoCapture(str(self.info.path))
        n, t0 = 0, None
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = ms / 1000.0 if ms and ms > 0 else n / self.info.fps
                t0 = t if t0 is None else t0
                yield Frame(index=n, time=float(t - t0),
                            rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth=None)
                n += 1
        finally:
            cap.release()
        if n == 0:
            raise InputError(self.info.path, "no frame could be decoded (file truncated?)")
        if self.info.n_frames and n < self.info.n_frames:
            _short_failure(self, n, f"the container lists {self.info.n_frames} frames "
                                    "(file truncated?)", listed=True)


register(Reader("video", detect, lambda p, **_: open_video(p), order=30, file_exts=VIDEO_EXTS,
                what=f"a video {'/'.join(sorted(VIDEO_EXTS))}"))
