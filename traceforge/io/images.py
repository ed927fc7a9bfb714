"""A folder of still images (.png .jpg .jpeg), read in natural order (img2 before img10).

The frame rate comes from the sidecar (applied by :func:`traceforge.io.open_source`); without
one it is assumed to be 30 fps and ``info.extra['fps_assumed']`` is True. ``Frame.time`` is
``index / info.fps``, read when the frame is yielded so a sidecar fps applies. All images must have
the size of the first one. No undistortion happens here.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from traceforge.io.base import BaseSource
from traceforge.io.errors import InputError
from traceforge.io.readers import Reader, register
from traceforge.types import Frame, SourceInfo

log = logging.getLogger(__name__)

IMAGE_EXTS = frozenset({".png", ".jpg", ".jpeg"})
DEFAULT_FPS = 30.0


def natural_key(name: str) -> list:
    """Sort key that orders digit runs by value: ``img2`` < ``img10``."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t.lower())
            for t in re.split(r"(\d+)", name) if t]


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder`` (not hidden), in natural order."""
    files = [p for p in folder.iterdir()
             if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTS]
    return sorted(files, key=lambda p: natural_key(p.name))


def is_image_folder(folder: Path) -> bool:
    """True for a folder holding >= 2 images that make up most (> half) of its files.

    Subfolders are not looked at here; :func:`traceforge.io.discover.discover` adds the rule that
    a folder with inputs below it is not itself an image folder.
    """
    if not folder.is_dir():
        return False
    files = [p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")]
    n_img = sum(p.suffix.lower() in IMAGE_EXTS for p in files)
    return n_img >= 2 and n_img * 2 > len(files)


def detect(path: Path) -> bool:
    return is_image_folder(path)


def read_rgb(path: Path) -> np.ndarray:
    """Read one image as (H, W, 3) uint8 RGB; InputError if it cannot be decoded."""
    # imdecode instead of imread: works for non-ASCII paths too.
    buf = np.fromfile(str(path), dtype=np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if bgr is None:
        raise InputError(path, "not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class ImageFolderSource(BaseSource):
    def __init__(self, folder: Path):
        self.files = list_images(folder)
        if len(self.files) < 1:
            raise InputError(folder, "no images (.png .jpg .jpeg) in the folder")
        first = read_rgb(self.files[0])
        h, w = first.shape[:2]
        self.info = SourceInfo(path=folder, kind="images", fps=DEFAULT_FPS, width=w, height=h,
                               n_frames=len(self.files), extra={"fps_assumed": True})

    def frames(self) -> Iterator[Frame]:
        size = (self.info.height, self.info.width)
        for i, p in enumerate(self.files):
            rgb = read_rgb(p)
            if rgb.shape[:2] != size:
                raise InputError(p, f"image is {rgb.shape[1]}x{rgb.shape[0]}, but the first "
                                    f"image of the folder is {size[1]}x{size[0]}")
            yield Frame(index=i, time=i / self.info.fps, rgb=rgb, depth=None)


def open_images(folder: Path) -> ImageFolderSource:
    return ImageFolderSource(Path(folder))


register(Reader("images", detect, lambda p, **_: open_images(p), order=20, folder="leaf",
                what="a folder of images"))
