"""Closed-form checks of the geometry conventions."""

import numpy as np

from traceforge import geometry as geo


def random_pose(rng, angle=0.3, dist=0.5):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    import cv2

    R, _ = cv2.Rodrigues(axis * angle)
    return geo.se3(R, rng.normal(size=3) * dist)


def test_grid_convention():
    g = geo.grid_points(640, 480, 20)
    assert g.shape == (400, 2)
    assert np.allclose(g[0], [32, 24]) and np.allclose(g[19], [640 - 32, 24])
    assert np.allclose(g[20], [32, 24 + (480 - 48) / 19])  # row-major: k = row * 20 + col
    assert np.allclose(g[-1], [608, 456])


def test_lift_project_roundtrip():
    K = geo.intrinsics(500, 510, 319.5, 239.5)
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 640, size=(100, 2))
    z = rng.uniform(0.5, 5, size=100)
    p = geo.lift(uv, z, K)
    assert np.allclose(p[:, 2], z)
    # [X, Y, Z] = Z K^-1 [u, v, 1]
    ref = (np.linalg.inv(K) @ np.c_[uv, np.ones(100)].T).T * z[:, None]
    assert np.allclose(p, ref)
    assert np.allclose(geo.project(p, K), np.c_[uv, z])


def test_pose_chain_and_inverse():
    rng = np.random.default_rng(1)
    T = random_pose(rng)
    p = rng.normal(size=(10, 3))
    assert np.allclose(geo.transform(geo.invert(T), geo.transform(T, p)), p)
    assert np.allclose(geo.invert(T) @ T, np.eye(4))
    # p_ref = R_ref (p_w - t_ref) with t_ref the camera centre
    c = geo.camera_centres(T)
    assert np.allclose(geo.transform(T, p), (T[:3, :3] @ (p - c).T).T)


def test_pose_errors_and_umeyama():
    rng = np.random.default_rng(2)
    A = random_pose(rng, angle=0.2)
    import cv2

    R_small, _ = cv2.Rodrigues(np.array([0.0, np.radians(2.0), 0.0]))
    B = geo.se3(R_small, [0, 0, 0]) @ A
    rot, _ = geo.pose_errors(B, A)
    assert abs(rot - 2.0) < 1e-6
    src = rng.normal(size=(50, 3))
    s, R, t = 2.5, A[:3, :3], np.array([1.0, 2.0, 3.0])
    dst = s * src @ R.T + t
    s2, R2, t2 = geo.umeyama(src, dst)
    assert abs(s2 - s) < 1e-9 and np.allclose(R2, R) and np.allclose(t2, t)


def test_sample_depth_bilinear_and_edges():
    d = np.tile(np.linspace(1.0, 1.2, 11)[None], (5, 1)).astype(np.float32)
    z = geo.sample_depth(d, np.array([[2.5, 2.0], [0.0, 0.0], [10.0, 4.0], [-1.0, 0.0], [np.nan, 1]]))
    assert np.allclose(z[:3], [1.05, 1.0, 1.2]) and np.isnan(z[3:]).all()
    edge = np.ones((4, 4), np.float32)
    edge[:, 2:] = 3.0
    e = geo.sample_depth(edge, np.array([[1.4, 1.0], [1.6, 1.0]]))
    assert np.allclose(e, [1.0, 3.0])  # nearest side, never a blend across the edge
    holes = np.ones((4, 4), np.float32)
    holes[1, 1] = 0
    assert np.isnan(geo.sample_depth(holes, np.array([[1.0, 1.0]])))[0]


def _pnp_scene(rng, n=200, outliers=40, noise_px=0.3):
    """World points in front of a camera at a random pose, their noisy pixels, and gross outliers."""
    K = geo.intrinsics(500, 500, 320, 240)
    cam_from_world = random_pose(rng, angle=0.2, dist=0.2)
    X_cam = np.c_[rng.uniform(-1, 1, n), rng.uniform(-0.8, 0.8, n), rng.uniform(2, 5, n)]
    X = geo.transform(geo.invert(cam_from_world), X_cam)
    uv = geo.project(X_cam, K)[:, :2] + rng.normal(scale=noise_px, size=(n, 2))
    bad = rng.choice(n, outliers, replace=False)
    uv[bad] += rng.uniform(20, 60, size=(outliers, 2)) * rng.choice([-1, 1], size=(outliers, 2))
    return K, cam_from_world, X, uv, bad


def test_pnp_refined_recovers_the_pose_and_drops_outliers():
    rng = np.random.default_rng(3)
    K, gt, X, uv, bad = _pnp_scene(rng)
    pose, inl, err = geo.pnp_refined(X, uv, K, 2.0, 20)
    rot, trans = geo.pose_errors(pose[None], gt[None])
    assert rot[0] < 0.1 and trans[0] < 0.005, (rot, trans)  # degrees, metres (points 2-5 m away)
    assert not set(inl.tolist()) & set(bad.tolist()) and len(inl) >= 155
    assert 0.2 < err < 0.6  # the median inlier error is the pixel noise (0.3 px per axis)
    # From a nearby guess (the previous frame's pose): the same pose, without RANSAC.
    near = geo.se3(geo.rotation_from_rotvec([0.01, 0, 0]), [0.01, 0, 0]) @ gt
    pose2, inl2, _ = geo.pnp_refined(X, uv, K, 2.0, 20, init=near, rounds=1)
    assert np.allclose(pose2, pose, atol=1e-3) and set(inl2.tolist()) == set(inl.tolist())
    # Too few points, or too few inliers: no pose.
    assert geo.pnp_refined(X[:5], uv[:5], K, 2.0, 5)[0] is None
    assert geo.pnp_refined(X, uv, K, 2.0, 190)[0] is None
