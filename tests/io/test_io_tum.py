import numpy as np
import pytest

from traceforge.io import open_source
from traceforge.io.errors import InputError
from traceforge.io.tum import associate, read_tum_groundtruth, tum_frame_timestamps
from traceforge.synthetic.writers import TUM_T0, write_tum
from io_fixtures import K, depth, rgb  # noqa: F401  (pytest fixtures)


def test_tum_round_trip(tmp_path, rgb, depth, K):
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    src = open_source(folder)
    info = src.info
    assert (info.kind, info.width, info.height, info.n_frames) == ("tum", 64, 48, 10)
    assert info.fps == pytest.approx(30) and info.has_depth
    np.testing.assert_allclose(info.K, K)
    assert info.extra["dropped_unmatched"] == 0
    frames = list(src.frames())
    np.testing.assert_array_equal(np.stack([f.rgb for f in frames]), rgb)
    got = np.stack([f.depth for f in frames])
    assert got.dtype == np.float32 and got.shape == depth.shape
    assert np.abs(got - depth).max() <= 0.5 / 5000 + 1e-6  # uint16 at 5000 per metre
    assert np.all(got[:, :4, :4] == 0)  # holes stay unknown
    assert [f.time for f in frames] == pytest.approx(np.arange(10) / 30, abs=1e-5)
    ts = tum_frame_timestamps(folder)
    np.testing.assert_allclose(ts, TUM_T0 + np.arange(10) / 30, atol=1e-6)
    np.testing.assert_allclose(info.extra["timestamps"], ts)


def test_unmatched_rgb_frames_are_dropped(tmp_path, rgb, depth, K):
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    lines = (folder / "depth.txt").read_text().splitlines(keepends=True)
    # remove the depth of frames 3 and 7: their neighbours are 33 ms away (> 20 ms)
    keep = [ln for ln in lines if not any(f"{TUM_T0 + i / 30:.6f} " in ln for i in (3, 7))]
    (folder / "depth.txt").write_text("".join(keep))
    src = open_source(folder)
    assert src.info.n_frames == 8 and src.info.extra["dropped_unmatched"] == 2
    frames = list(src.frames())
    assert [f.index for f in frames] == list(range(8))
    np.testing.assert_array_equal(frames[3].rgb, rgb[4])
    assert len(src.info.extra["timestamps"]) == 8


def test_depth_keeps_its_own_time(tmp_path, rgb, depth, K):
    # Kinect colour and depth are up to ~13 ms apart (TUM fr1): each frame keeps its depth's stamp.
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    names = [ln.split()[1] for ln in (folder / "depth.txt").read_text().splitlines() if not ln.startswith("#")]
    offsets = 0.001 * (np.arange(10) % 4) * 4  # 0, 4, 8, 12 ms after the colour
    (folder / "depth.txt").write_text("".join(
        f"{TUM_T0 + i / 30 + offsets[i]:.6f} {n}\n" for i, n in enumerate(names)))
    frames = list(open_source(folder).frames())
    assert len(frames) == 10
    np.testing.assert_allclose([f.depth_time - f.time for f in frames], offsets, atol=2e-6)


def test_associate_nearest_within_tolerance():
    rgb_t = np.array([0.0, 0.033, 0.066, 0.5])
    depth_t = np.array([0.06, 0.001, 0.04])  # unsorted on purpose
    assert associate(rgb_t, depth_t).tolist() == [1, 2, 0, -1]
    assert associate(rgb_t, np.array([])).tolist() == [-1] * 4


def test_groundtruth_is_camera_to_world(tmp_path, rgb, depth, K):
    rng = np.random.default_rng(1)
    cam_from_world = []
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x, y, z, w = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
        cam_from_world.append(T)
    cam_from_world = np.array(cam_from_world)
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30, cam_from_world=cam_from_world)
    ts, world_from_cam = read_tum_groundtruth(folder)
    np.testing.assert_allclose(ts, tum_frame_timestamps(folder))
    np.testing.assert_allclose(world_from_cam @ cam_from_world, np.tile(np.eye(4), (10, 1, 1)),
                               atol=1e-7)


def test_missing_list_and_bad_line(tmp_path, rgb, depth, K):
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    (folder / "rgb.txt").write_text("# header\n1700000000.0\n")
    with pytest.raises(InputError, match=r"rgb\.txt: line 2"):
        open_source(folder)


def test_no_depth_within_tolerance(tmp_path, rgb, depth, K):
    folder = write_tum(tmp_path / "scene", rgb, depth, K, fps=30)
    (folder / "depth.txt").write_text("123.0 depth/x.png\n")
    with pytest.raises(InputError, match=r"scene: no rgb frame has a depth image"):
        open_source(folder)
