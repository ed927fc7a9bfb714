"""Depth from a separate depth camera, registered to the colour camera, against closed-form planes."""

from __future__ import annotations

import numpy as np

from traceforge import geometry as geo
from traceforge.io.register import DepthToColor


def plane_depth(K, size, cam_from_world, n, d):
    """Exact z-depth (H, W) of the plane n.x = d (world) seen by a pinhole camera."""
    W, H = size
    vv, uu = np.mgrid[0:H, 0:W]
    rays = geo.lift(np.stack([uu, vv], -1).reshape(-1, 2).astype(np.float64), np.ones(H * W), K)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    c = -R.T @ t  # camera centre in the world
    dirs = rays @ R  # world directions of rays with camera z = 1
    s = (d - n @ c) / (dirs @ n)  # so that c + s * dir lies on the plane; z in the camera is s
    return s.reshape(H, W)


def test_tilted_plane_registers_to_the_colour_cameras_exact_depth():
    n, d = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0]), 1.5
    K_c = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    K_d = np.array([[585.0, 0, 320.0], [0, 583.0, 241.0], [0, 0, 1]])
    color_from_world = np.eye(4)
    rot = np.array([[np.cos(0.01), 0, np.sin(0.01)], [0, 1, 0], [-np.sin(0.01), 0, np.cos(0.01)]])
    color_from_depth = geo.se3(rot, np.array([-0.025, 0.001, 0.002]))
    depth_from_world = geo.invert(color_from_depth) @ color_from_world
    raw = plane_depth(K_d, (640, 480), depth_from_world, n, d).astype(np.float32)
    raw[200:220, 300:340] = 0  # a hole in the depth image stays unknown
    reg = DepthToColor(K_d, K_c, color_from_depth, raw.shape, (640, 480))(raw)
    exact = plane_depth(K_c, (640, 480), color_from_world, n, d)
    ok = reg > 0
    # The depth camera's narrower view covers the middle of the colour image.
    assert ok[60:420, 80:560].mean() > 0.97
    err = np.abs(reg[ok] - exact[ok])
    assert np.median(err) < 2e-3 and np.percentile(err, 99) < 6e-3, (np.median(err), np.percentile(err, 99))
    # Taking the raw depth as registered is off by centimetres.
    assert np.median(np.abs(raw[ok & (raw > 0)] - exact[ok & (raw > 0)])) > 0.01
    # The hole (about 20x40 depth pixels) maps to a hole of about 18x36 colour pixels.
    assert 400 < int((~ok[160:260, 240:360]).sum()) < 1000


def test_nearest_surface_wins_where_two_land_on_one_pixel():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    raw = np.full((48, 64), 2.0, np.float32)
    raw[20:28, 28:36] = 1.0  # a near square in front of a far wall
    T = geo.se3(np.eye(3), np.array([-0.05, 0.0, 0.0]))  # the colour camera 5 cm to the right
    reg = DepthToColor(K, K, T, raw.shape, (64, 48))(raw)
    # Near points move 5 px left, far ones 2.5 px: the square hides the wall it now covers, and the
    # wall it uncovers on its right was never seen by the depth camera, so it stays unknown.
    row = reg[24]
    assert np.all(row[23:31] == 1.0)
    assert np.all(row[31:33] == 0)
    assert np.all(row[34:60] == 2.0)
