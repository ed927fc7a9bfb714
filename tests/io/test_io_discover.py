import os

import numpy as np
import pytest

from traceforge.io import detect_kind, discover
from traceforge.synthetic.writers import write_images, write_mcap, write_tum, write_video
from io_fixtures import K, depth, rgb  # noqa: F401  (pytest fixtures)


@pytest.fixture
def tree(tmp_path, rgb, depth, K):
    r = tmp_path / "data"
    write_video(r / "b" / "Clip2.MP4", rgb[:2], fps=30)
    (r / "b" / "Clip2.json").write_text("{}")  # sidecar: not an input
    (r / "b" / "notes.txt").write_text("hello")  # not an input
    write_video(r / "a.mkv", rgb[:2], fps=30)
    write_mcap(r / "rec.mcap", rgb[:2], None, None, fps=30)
    write_tum(r / "tum_scene", rgb[:2], depth[:2], K, fps=30)  # has image folders inside
    write_images(r / "shots", rgb[:3])
    (r / "shots" / "traceforge.json").write_text("{}")
    write_images(r / "one_image", rgb[:1])  # < 2 images: not an input
    write_images(r / "nested" / "inner", rgb[:2])
    (r / "nested" / "loose.png").write_bytes(b"")  # parent of an input: not an image folder
    write_images(r / ".hidden", rgb[:2])
    return r


def test_discover_tree(tree):
    got = discover([tree])
    rel = [str(p.relative_to(tree)) for p in got]
    assert rel == sorted(rel) == ["a.mkv", "b/Clip2.MP4", "nested/inner", "rec.mcap", "shots",
                                  "tum_scene"]
    assert [detect_kind(p) for p in got] == ["video", "video", "images", "mcap", "images", "tum"]


def test_discover_explicit_paths_and_duplicates(tree):
    notes = tree / "b" / "notes.txt"
    got = discover([tree / "rec.mcap", notes, tree, tree / "shots", tree / "missing.mp4"])
    assert notes in got and tree / "missing.mp4" in got  # explicit: reported later as failed
    assert len(got) == len(set(got)) == 8
    assert got == discover([tree / "missing.mp4", tree, notes])  # order of arguments is irrelevant


def test_discover_follows_no_symlink_loop(tree):
    os.symlink(tree, tree / "nested" / "loop")
    got = discover([tree])
    assert len(got) == len({os.path.realpath(p) for p in got})


def test_detect_kind_rejects_unknown(tmp_path):
    (tmp_path / "x.bin").write_bytes(np.zeros(4, np.uint8).tobytes())
    assert detect_kind(tmp_path / "x.bin") is None
    assert detect_kind(tmp_path) is None


def test_open_source_missing_and_unknown(tmp_path):
    from traceforge.io import InputError, Source, open_source

    with pytest.raises(InputError, match=r"nothing\.mp4: no such file"):
        open_source(tmp_path / "nothing.mp4")
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(InputError, match=r"x\.json: not a supported input file"):
        open_source(tmp_path / "x.json")
    write_images(tmp_path / "shots", np.zeros((2, 24, 24, 3), np.uint8))
    assert isinstance(open_source(tmp_path / "shots"), Source)
