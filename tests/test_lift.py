"""Lifting into the reference camera against closed-form cases."""

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.lift import image_space, point_depth, to_reference
from traceforge.types import Cameras, Tracks


def test_static_points_stay_put_whatever_the_camera_does():
    K = geo.intrinsics(300, 300, 160, 120)
    rng = np.random.default_rng(0)
    uv0 = rng.uniform([20, 20], [300, 220], size=(50, 2))
    z0 = rng.uniform(1, 3, size=50)
    p_ref = geo.lift(uv0, z0, K)
    T = 5
    poses = [np.eye(4)]
    for t in range(1, T):
        R, _ = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]) * t)
        poses.append(geo.se3(R, [0.03 * t, -0.01 * t, 0.02 * t]))
    poses = np.stack(poses)
    p_t = geo.transform(poses[:, None], p_ref[None])  # (T, N, 3)
    uvz_t = geo.project(p_t, K)
    tracks = Tracks(uv=uvz_t[..., :2].astype(np.float32), vis=np.ones((T, 50), bool))
    cams = Cameras(ok=True, K=K, cam_from_ref=poses, point_depth=uvz_t[..., 2])
    z = point_depth(tracks, cams, 0.05, 0.1, 20)
    uvz, valid = to_reference(tracks, z, cams)
    assert valid.all()
    assert np.abs(uvz - np.c_[uv0, z0][None]).max() < 1e-3  # float32 pixels, metres


def test_moving_point_and_invalid_pose():
    K = geo.intrinsics(100, 100, 50, 50)
    # a point 2 m ahead moves 10 cm right while the camera stays: the trace moves 5 px per 10 cm
    tracks = Tracks(uv=np.array([[[50, 50]], [[55, 50]], [[60, 50]]], np.float32), vis=np.ones((3, 1), bool))
    poses = np.stack([np.eye(4)] * 3)
    poses[2] = np.nan  # no pose for frame 2
    cams = Cameras(ok=True, K=K, cam_from_ref=poses, point_depth=np.full((3, 1), 2.0))
    uvz, valid = to_reference(tracks, np.full((3, 1), 2.0), cams)
    assert valid[:, 0].tolist() == [True, True, False]
    assert np.allclose(uvz[1, 0], [55, 50, 2.0]) and np.isnan(uvz[2]).all()
    uvz2, v2 = image_space(tracks)
    assert np.isnan(uvz2[..., 2]).all() and v2.all()


def _edge_scene(T: int = 6):
    """A still camera over a box face at 1.0 m in front of a wall at 2.0 m (the edge at u = 40)."""
    K = geo.intrinsics(100, 100, 40, 30)
    depth = np.full((T, 60, 80), 2.0, np.float32)
    depth[:, :, :40] = 1.0
    return K, depth, np.stack([np.eye(4)] * T)


def test_a_track_a_pixel_off_at_a_depth_edge_keeps_its_surface():
    """The track of a point on the box at u = 38.6 wanders to u = 40.2 (across the edge) in frames
    2-3: the wall's 2.0 m there is a jump from the box's 1.0 m, so it takes the box's depth within
    2 px (sampling reads the map) or none (a backend's own per-point depth)."""
    K, depth, poses = _edge_scene()
    u = np.array([38.6, 38.8, 40.2, 40.4, 39.0, 38.7])
    tracks = Tracks(uv=np.stack([u, np.full(6, 30.0)], -1)[:, None].astype(np.float32), vis=np.ones((6, 1), bool))
    z_plain = point_depth(tracks, Cameras(ok=True, K=K, cam_from_ref=poses, depth=depth), 0.05, 0.1, 20)
    assert np.allclose(z_plain[:, 0], [1, 1, 2, 2, 1, 1])  # without the check: the wall, twice
    z = point_depth(tracks, Cameras(ok=True, K=K, cam_from_ref=poses, depth=depth), 0.05, 0.1, 20,
                    continuity_px=2, continuity_tol=0.03)
    assert np.allclose(z[:, 0], 1.0)
    cams = Cameras(ok=True, K=K, cam_from_ref=poses, depth=depth, point_depth=z_plain)
    z_own = point_depth(tracks, cams, 0.05, 0.1, 20, continuity_px=2, continuity_tol=0.03)
    assert np.allclose(z_own[[0, 1, 4, 5], 0], 1.0) and np.isnan(z_own[[2, 3], 0]).all()


def test_a_point_that_really_moves_in_depth_gets_its_depth_back():
    """A point that steps from 1.0 m to 1.5 m and stays there: not trusted for MAX_DEPTH_SKIPS
    frames, then taken (it moved), and followed from there."""
    from traceforge.lift import MAX_DEPTH_SKIPS

    K, depth, poses = _edge_scene(8)
    pd = np.array([1.0, 1.0, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5])[:, None]
    tracks = Tracks(uv=np.full((8, 1, 2), 20.0, np.float32), vis=np.ones((8, 1), bool))
    cams = Cameras(ok=True, K=K, cam_from_ref=poses, depth=depth, point_depth=pd)
    z = point_depth(tracks, cams, 0.05, 0.1, 20, continuity_px=2, continuity_tol=0.03)[:, 0]
    skipped = slice(2, 2 + MAX_DEPTH_SKIPS)
    assert np.isnan(z[skipped]).all() and np.allclose(z[2 + MAX_DEPTH_SKIPS:], 1.5) and np.allclose(z[:2], 1.0)
