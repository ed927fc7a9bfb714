"""The COLMAP backend's checks before 3D (traceforge/camera/_checks.py) on the synthetic orbit's exact
tracks, poses and depth: right cameras and depth pass, a rotation error, a wrong pose and a wrong depth
map are caught."""

from __future__ import annotations

import numpy as np

from traceforge import geometry as geo
from traceforge.camera._checks import depth_vs_points, frame_reprojection, median_depth, rotation_disagreement


def _truth(rgbd_scene):
    seq = rgbd_scene
    q = geo.grid_points(seq.rgb.shape[2], seq.rgb.shape[1], 20)
    gt = seq.ground_truth_tracks(q)
    static = ~gt["moving"]
    return seq, gt, static


def _disagreement(seq, gt, static, poses):
    T = len(poses)
    pts = gt["xyz_ref"][0][static]
    z = np.array([median_depth(poses[t], pts) for t in range(T)])
    return rotation_disagreement(gt["uv"], gt["vis"] & static[None], poses, np.ones(T, bool), seq.K, z, 1.5)


def test_true_rotations_agree_with_the_image_motion_and_a_wrong_one_does_not(rgbd_scene):
    seq, gt, static = _truth(rgbd_scene)
    poses = gt["cam_from_ref"]
    d = _disagreement(seq, gt, static, poses)
    assert np.nanpercentile(d, 90) <= 0.1, d  # the backend's gate is 0.25 deg
    # Wrong rotations: a 1.5 deg turn about the optical axis added at every 8th frame. Each such step
    # disagrees by the turn less the step's allowance (its translation's angle at the scene, ~0.5 deg
    # on this orbit); the backend gates the 90th percentile over a chunk's steps, so wrong steps in a
    # tenth of them make it 2D. Slow drift, a little each step, is below this check.
    bad = poses.copy()
    for t in range(8, len(poses), 8):
        bad[t:] = geo.se3(geo.rotation_from_rotvec(np.radians([0, 0, 1.5])), np.zeros(3)) @ bad[t:]
    d_bad = _disagreement(seq, gt, static, bad)
    jumps = np.arange(8, len(poses), 8)
    assert np.all(d_bad[jumps] >= 0.7) and np.nanmax(np.delete(d_bad, jumps)) <= 0.1, d_bad
    assert np.nanpercentile(d_bad, 90) > 0.25

def test_a_frames_registration_and_depth_map_against_the_points(rgbd_scene):
    seq, gt, static = _truth(rgbd_scene)
    t, X = 30, gt["xyz_ref"][0]
    pose = gt["cam_from_ref"][t]
    err, n = frame_reprojection(gt["uv"][t], gt["vis"][t], pose, seq.K, X, static)
    assert err < 1e-6 and n >= 100
    off = geo.se3(geo.rotation_from_rotvec(np.radians([0, 0.5, 0])), np.zeros(3)) @ pose
    assert frame_reprojection(gt["uv"][t], gt["vis"][t], off, seq.K, X, static)[0] > 1.5  # the 1.5 px gate
    # The frame's own depth map against the static points seen in it (pixel-centre depth: ~0.1 %).
    pts = X[static & gt["vis"][t]]
    d, nd = depth_vs_points(seq.depth[t], pose, seq.K, pts)
    assert d <= 0.01 and nd >= 100
    assert depth_vs_points(seq.depth[t] * 1.1, pose, seq.K, pts)[0] > 0.06  # the backend's gate is 6 %
    assert depth_vs_points(np.zeros_like(seq.depth[t]), pose, seq.K, pts)[1] == 0  # nothing to check


def test_a_camera_at_rest_is_told_from_one_that_moves_by_the_grid_tracks(scene):
    """Exact tracks of the first query grid (a box moves in both scenes): a camera at rest keeps
    its static points within REST_PX, so it is at rest; an orbiting camera's move, and the static
    scene's points shifted by 2 px at the end (a camera that moved a little), are not."""
    from types import SimpleNamespace

    from traceforge.camera._checks import REST_FRAC, at_rest
    from traceforge.types import Tracks

    def tracks(camera):
        seq = scene(width=320, height=240, n_frames=24, camera=camera, object_motion=[(4, 20)], seed=3)
        g = seq.ground_truth_tracks(geo.grid_points(320, 240, 20))
        return Tracks(uv=g["uv"].astype(np.float32), vis=g["vis"], tracker="truth")

    clip = SimpleNamespace(queries=(0,))
    still = tracks("static")
    frac = at_rest(clip, still)
    assert frac is not None and REST_FRAC <= frac <= 1.0
    assert at_rest(clip, tracks("orbit")) is None
    nudged = Tracks(uv=still.uv.copy(), vis=still.vis, tracker="truth")
    nudged.uv[-1] += 2.0
    assert at_rest(clip, nudged) is None
    few = Tracks(uv=still.uv, vis=still.vis & (np.arange(still.vis.shape[1]) < 30), tracker="truth")
    assert at_rest(clip, few) is None  # too few points seen throughout to tell
