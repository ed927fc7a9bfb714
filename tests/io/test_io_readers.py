"""Readers are registered, not listed by hand: a new input format is one module that calls
``register(Reader(...))``, and ``discover`` and ``open_source`` take it with no other change."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from traceforge.io import detect_kind, discover, open_source, readers
from traceforge.io.base import BaseSource
from traceforge.io.readers import _READERS, Reader, register
from traceforge.types import Frame, SourceInfo


class NpyClip(BaseSource):
    """A toy format for the test: frames stacked in one .npy file (T, H, W, 3) uint8."""

    def __init__(self, path: Path):
        self._rgb = np.load(path)
        T, H, W, _ = self._rgb.shape
        self.info = SourceInfo(path=path, kind="npyclip", fps=10.0, width=W, height=H, n_frames=T)

    def frames(self):
        for i, rgb in enumerate(self._rgb):
            yield Frame(index=i, time=i / 10.0, rgb=rgb)


@pytest.fixture
def npyclip():
    reader = register(Reader("npyclip", lambda p: p.is_file() and p.suffix == ".npyclip",
                             lambda p, **_: NpyClip(p), order=35, file_exts=frozenset({".npyclip"})))
    yield reader
    _READERS.pop("npyclip")


def test_the_built_in_readers_in_detection_order():
    assert [r.kind for r in readers()] == ["tum", "images", "video", "mcap"]
    assert {r.kind: r.folder for r in readers()} == {"tum": "whole", "images": "leaf", "video": None, "mcap": None}


def test_a_new_format_is_one_registration(tmp_path, npyclip):
    rgb = np.random.default_rng(0).integers(0, 255, (5, 24, 32, 3), dtype=np.uint8)
    (tmp_path / "deep").mkdir()
    with open(tmp_path / "deep" / "take.npyclip", "wb") as f:
        np.save(f, rgb)
    (tmp_path / "notes.txt").write_text("not an input")
    found = discover([tmp_path])
    assert found == [tmp_path / "deep" / "take.npyclip"] and detect_kind(found[0]) == "npyclip"
    with open_source(found[0]) as src:
        frames = list(src.frames())
    assert src.info.kind == "npyclip" and len(frames) == 5
    np.testing.assert_array_equal(frames[3].rgb, rgb[3])
