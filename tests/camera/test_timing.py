"""Closed-form checks of the rolling-shutter and depth-timing corrections (camera/_timing.py)."""

from __future__ import annotations

import numpy as np

from traceforge import geometry as geo
from traceforge.camera import _timing

K = geo.intrinsics(500.0, 500.0, 319.5, 239.5)
H = 480


def test_unroll_pixels_recovers_the_global_shutter_view():
    # Points seen by a camera turning at 3 rad/s (about 170 deg/s) with a 30 ms readout: each row
    # is exposed at its own pose. Un-rolling must give the middle row's (global-shutter) pixels.
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(1.5, 3.0, 200)]
    w = np.array([0.4, 3.0, -0.5])
    tau = 0.03
    seen = geo.project(p, K)[:, :2]
    for _ in range(20):  # the row a point lands on depends on the pose it is seen at: fixed point
        s = _timing.row_offsets(seen[:, 1], H, tau)
        seen = geo.project(geo.rotate(w[None] * s[:, None], p), K)[:, :2]
    shift = np.linalg.norm(seen - geo.project(p, K)[:, :2], axis=1)
    assert np.median(shift) > 5  # the effect is large at this speed
    fixed = _timing.unroll_pixels(seen, w, K, H, tau)
    np.testing.assert_allclose(fixed, geo.project(p, K)[:, :2], atol=1e-6)


def test_depth_at_colour_follows_the_motion_between_colour_and_depth():
    # A slanted plane; the depth image is taken 10 ms after the colour image, the camera turning at
    # 3 rad/s and moving 0.3 m/s. Read naively at the colour pixel, depth is off by centimetres.
    n, d = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0]), 2.0
    w, vel, dt = np.array([0.2, 3.0, 0.1]), np.array([0.3, 0.0, 0.0]), 0.01
    motion = geo.se3(geo.rotation_from_rotvec(w * dt), vel * dt)  # depth_cam_from_colour_cam
    vv, uu = np.mgrid[0:H, 0:640]
    rays_d = geo.lift(np.stack([uu, vv], -1).reshape(-1, 2).astype(float), np.ones(H * 640), K)
    # The plane in the depth camera's frame: n_d . q = d_d.
    R, t = motion[:3, :3], motion[:3, 3]
    n_d = R @ n
    d_d = d + n_d @ t
    depth = (d_d / (rays_d @ n_d)).reshape(H, 640).astype(np.float32)
    uv = np.array([[100.0, 80.0], [320.0, 240.0], [500.0, 400.0], [250.0, 350.0]])
    rays_c = geo.lift(uv, np.ones(len(uv)), K)
    truth = d / (rays_c @ n)
    got = _timing.depth_at_colour(depth, uv, K, 0.05, w, vel, dt)
    np.testing.assert_allclose(got, truth, rtol=2e-4)
    naive = geo.sample_depth(depth, uv)
    assert np.max(np.abs(naive - truth)) > 0.02


def test_velocities_from_poses():
    times = np.array([0.0, 0.03, 0.07, 0.10])
    w, v = np.array([0.5, -1.0, 2.0]), np.array([0.1, 0.0, -0.2])
    poses = np.stack([geo.se3(geo.rotation_from_rotvec(w * s), v * s) for s in times])
    poses[:, :3, 3] = v * times[:, None]  # pure velocities: translation as accumulated in the camera
    got_w, _ = _timing.velocities(poses, times)
    np.testing.assert_allclose(got_w, np.tile(w, (4, 1)), rtol=1e-6)
    poses[2] = np.nan  # a frame without a pose: its neighbours fall back to one-sided differences,
    got_w, _ = _timing.velocities(poses, times)  # it takes the difference across itself; the last
    np.testing.assert_allclose(got_w[:3], np.tile(w, (3, 1)), rtol=1e-6)  # frame has no pair left
    assert np.all(got_w[3] == 0)


def test_near_depth_edges_marks_a_margin_around_steps_and_holes():
    depth = np.full((40, 60), 2.0, np.float32)
    depth[:, 30:] = 1.0  # a step at column 30
    depth[5:8, 5:8] = 0.0  # a hole
    unsure = _timing.near_depth_edges(depth, margin_px=3, tol=0.05)
    assert unsure[20, 27:33].all() and not unsure[20, 26] and not unsure[20, 33]
    assert unsure[6, 2] and unsure[6, 10] and not unsure[6, 11]
    assert not unsure[30, 15] and not unsure[30, 45]  # flat surfaces
    tilted = np.tile(np.linspace(1.0, 1.2, 60, dtype=np.float32), (40, 1))  # a slope is not an edge
    assert not _timing.near_depth_edges(tilted, 3, 0.05).any()


def test_lift_puts_rolling_shutter_rows_at_the_middle_row_pose():
    # Static points seen by a rolling-shutter camera turning fast: lifted with the frame's
    # middle-row pose and Cameras.row_rotvec they land on their reference position.
    from traceforge.lift import to_reference
    from traceforge.types import Cameras, Tracks

    rng = np.random.default_rng(2)
    X = np.c_[rng.uniform(-0.8, 0.8, (50, 2)), rng.uniform(1.5, 3.0, 50)]  # reference camera
    w, tau = np.array([0.5, 2.5, 0.3]), 0.03
    mid = geo.se3(geo.rotation_from_rotvec(np.array([0.0, 0.1, 0.02])), np.array([0.02, 0.0, 0.01]))
    p_mid = geo.transform(mid, X)
    seen = geo.project(p_mid, K)[:, :2]
    for _ in range(20):  # each point at the pose of the row it lands on
        s = _timing.row_offsets(seen[:, 1], H, tau)
        p_row = geo.rotate(w[None] * s[:, None], p_mid)
        seen = geo.project(p_row, K)[:, :2]
    tracks = Tracks(uv=np.stack([geo.project(X, K)[:, :2], seen]).astype(np.float32), vis=np.ones((2, 50), bool))
    z = np.stack([X[:, 2], p_row[:, 2]])
    cams = Cameras(ok=True, K=K, cam_from_ref=np.stack([np.eye(4), mid]), depth=np.zeros((2, H, 640), np.float32),
                   row_rotvec=np.stack([np.zeros(3), w * tau / 2]))
    uvz, valid = to_reference(tracks, z, cams)
    assert valid.all()
    np.testing.assert_allclose(uvz[1], geo.project(X, K), atol=2e-3)  # float32 pixels
