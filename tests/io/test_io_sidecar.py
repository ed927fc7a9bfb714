import json

import numpy as np
import pytest

from traceforge.io import InputError, open_source
from traceforge.synthetic.writers import write_images, write_tum, write_video
from io_fixtures import K, depth, rgb  # noqa: F401  (pytest fixtures)


@pytest.fixture
def clip(tmp_path, rgb):
    return write_video(tmp_path / "clip.mp4", rgb, fps=30)


def _sidecar(path, d):
    path.write_text(d if isinstance(d, str) else json.dumps(d))


def test_K_matrix_instruction_and_segments(clip, K):
    _sidecar(clip.with_suffix(".json"), {
        "K": K.tolist(), "instruction": "stack the blocks",
        "segments": [{"frames": [0, 4], "instruction": "pick"},
                     {"seconds": [0.1, 0.3], "instruction": "place"}]})
    info = open_source(clip).info
    np.testing.assert_allclose(info.K, K)
    assert info.instruction == "stack the blocks"
    assert [(s.start, s.end, s.instruction) for s in info.segments] == [
        (0, 4, "pick"), (3, 9, "place")]  # seconds * 30 fps, rounded
    assert info.extra["sidecar"].endswith("clip.json")


def test_fx_fy_cx_cy_and_fps_override(clip):
    _sidecar(clip.with_suffix(".json"), {"fx": 60, "fy": 61, "cx": 32, "cy": 24, "fps": 10,
                                         "segments": [{"seconds": [0.0, 0.5]}]})
    info = open_source(clip).info
    np.testing.assert_allclose(info.K, [[60, 0, 32], [0, 61, 24], [0, 0, 1]])
    assert info.fps == 10
    assert (info.segments[0].start, info.segments[0].end) == (0, 5)  # with the sidecar fps


def test_sidecar_K_overrides_recording(tmp_path, rgb, depth, K):
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    _sidecar(tmp_path / "scene.json", {"fx": 70, "fy": 70, "cx": 30, "cy": 20})
    info = open_source(folder).info
    assert info.K[0, 0] == 70 and info.extra["K_source"] == "sidecar"


def test_folder_sidecar_inside(tmp_path, rgb):
    write_images(tmp_path / "shots", rgb)
    _sidecar(tmp_path / "shots" / "traceforge.json", {"fps": 12, "instruction": "wave"})
    info = open_source(tmp_path / "shots").info
    assert info.fps == 12 and info.instruction == "wave"


def test_distortion_from_sidecar_is_removed(clip, K):
    _sidecar(clip.with_suffix(".json"), {"K": K.tolist(), "dist": [-0.3, 0.1, 0, 0, 0]})
    src = open_source(clip)
    assert src.info.extra["undistorted"] is True and src.info.dist is None
    frames = list(src.frames())
    assert len(frames) == 10 and frames[0].rgb.shape == (48, 64, 3)


@pytest.mark.parametrize("content, field", [
    ("{not json", "not valid JSON"),
    ({"K": [[1, 0, 0], [0, 1, 0]]}, "'K'"),
    ({"fx": 50, "fy": 50, "cx": 32}, "'cy'"),
    ({"dist": [0.1, 0.2, 0.3]}, "'dist'"),
    ({"fps": -1}, "'fps'"),
    ({"segments": [{"frames": [5, 2]}]}, r"'segments\[0\]\.frames'"),
    ({"segments": [{"frames": [0, 2], "seconds": [0, 1]}]}, r"'segments\[0\]'"),
    ({"segments": [{"seconds": [0, "a"]}]}, r"'segments\[0\]\.seconds'"),
    ({"instruction": 3}, "'instruction'"),
    ({"depth_K": [[500, 0, 32], [0, 500, 24], [0, 0, 1]]}, "'color_from_depth' is missing"),
    ({"depth_K": [[500, 0, 32], [0, 500, 24], [0, 0, 1]], "color_from_depth": [[2, 0, 0, 0], [0, 1, 0, 0],
                                                                              [0, 0, 1, 0], [0, 0, 0, 1]]},
     "'color_from_depth' must be a 4x4 rigid"),
    ({"depth_K": [[0, 0, 32], [0, 500, 24], [0, 0, 1]], "color_from_depth": np.eye(4).tolist()}, "'depth_K'"),
    ([1, 2], "must be a JSON object"),
])
def test_invalid_sidecar(clip, content, field):
    _sidecar(clip.with_suffix(".json"), content)
    with pytest.raises(InputError, match=r"clip\.json: .*" + field):
        open_source(clip)
