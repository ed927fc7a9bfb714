"""Query frames and the per-query cuts of a chunk's tracks and cameras (traceforge.triplets)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.assemble import lift_stage, raw_arrays
from traceforge.config import ChunkConfig, Config
from traceforge.triplets import query_frames, rebase_cameras, slice_cameras, slice_tracks, triplet_key
from traceforge.types import Cameras, Chunk, Clip, Tracks


@pytest.mark.parametrize("start,end,stride,min_frames,expected", [
    (0, 24, 5, 8, [0, 5, 10, 15]),  # 20 leaves 4 frames
    (24, 48, 5, 8, [24, 29, 34, 39]),
    (10, 50, 0, 8, [10]),  # stride 0: one triplet per chunk
    (0, 6, 5, 8, [0]),  # a chunk shorter than query_min_frames keeps its start
    (0, 16, 4, 2, [0, 4, 8, 12]),
    (3, 40, 7, 10, [3, 10, 17, 24]),  # 31 leaves 9 < 10
])
def test_query_frames_are_exactly_as_specified(start, end, stride, min_frames, expected):
    cc = ChunkConfig(query_stride=stride, query_min_frames=min_frames)
    assert query_frames(Chunk(0, start, end), cc) == expected


def test_negative_stride_is_a_clear_error():
    with pytest.raises(ValueError, match="query_stride"):
        query_frames(Chunk(0, 0, 10), ChunkConfig(query_stride=-1))


def test_triplet_key():
    assert triplet_key("clip", 3, 120) == "clip-0003-000120"


def test_slicing_keeps_every_per_point_array():
    """A field a tracker adds to Tracks (e.g. a confidence, (T, N)) is cut like uv and vis and lands in raw.npz."""

    @dataclasses.dataclass
    class ConfTracks(Tracks):
        conf: np.ndarray | None = None

    T, n = 10, 4
    uv = np.arange(T * 2 * n * 2, dtype=np.float32).reshape(T, 2 * n, 2)
    vis = np.ones((T, 2 * n), bool)
    conf = np.random.default_rng(0).random((T, 2 * n)).astype(np.float32)
    tr = ConfTracks(uv=uv, vis=vis, tracker="x", conf=conf)
    sub = slice_tracks(tr, 1, n, 3)
    assert isinstance(sub, ConfTracks) and sub.tracker == "x"
    assert np.array_equal(sub.uv, uv[3:, n:]) and np.array_equal(sub.conf, conf[3:, n:])
    clip = Clip(chunk=Chunk(0, 100, 110), frames=np.zeros((T, 2, 2, 3), np.uint8), depth=None,
                indices=np.arange(100, 110), fps=10)
    raw = raw_arrays(clip, 3, sub, np.zeros((7, n, 3)), np.zeros((7, 4, 4)))
    assert raw["frames"].tolist() == list(range(103, 110)) and np.array_equal(raw["conf"], conf[3:, n:])
    assert set(raw) == {"frames", "uv", "vis", "conf", "uvz_ref", "cam_from_ref"}


def test_rebased_cameras_match_the_ground_truth(scene):
    seq = scene(width=160, height=120, n_frames=12, camera="orbit", seed=2)
    gt0 = seq.ground_truth_tracks(geo.grid_points(160, 120, 4), ref=0)["cam_from_ref"]
    gt5 = seq.ground_truth_tracks(geo.grid_points(160, 120, 4), ref=5)["cam_from_ref"]
    cams = Cameras(ok=True, K=seq.K, cam_from_ref=gt0, scale="metric")
    got = rebase_cameras(cams, 5)
    assert got.shape == (7, 4, 4) and np.array_equal(got[0], np.eye(4))
    assert np.abs(got - gt5).max() < 1e-9


def test_a_query_frame_without_a_pose_is_2d_with_its_reason():
    T, n = 6, 4
    poses = np.tile(np.eye(4), (T, 1, 1))
    poses[2] = np.nan
    cams = Cameras(ok=True, K=np.eye(3), cam_from_ref=poses, depth=np.ones((T, 8, 8), np.float32), scale="metric")
    tracks = Tracks(uv=np.full((T, 2 * n, 2), 3.0, np.float32), vis=np.ones((T, 2 * n), bool))
    q = slice_cameras(cams, 1, n, 2)
    mode, uvz, valid, reason, _ = lift_stage(slice_tracks(tracks, 1, n, 2), q, Config())
    assert mode == "2d" and "no camera pose" in reason and np.isnan(uvz[..., 2]).all()
    mode0, *_ = lift_stage(slice_tracks(tracks, 0, n, 0), slice_cameras(cams, 0, n, 0), Config())
    assert mode0 == "3d"
