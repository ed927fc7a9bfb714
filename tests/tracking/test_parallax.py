"""The static layer's plane plus parallax (traceforge.tracking._parallax) against exact projections:
a camera that slides sideways and turns over a floor with points off it at known depths."""

from __future__ import annotations

import cv2
import numpy as np

from traceforge.tracking._parallax import Parallax

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def _scene(rng, n_floor=120, n_off=30):
    """World points (n, 3): a floor 3 m ahead of the first camera (z = 3) and points 0.5-1.5 m in front of it."""
    floor = np.c_[rng.uniform(-1.5, 1.5, n_floor), rng.uniform(-1.0, 1.0, n_floor), np.full(n_floor, 3.0)]
    off = np.c_[rng.uniform(-1.0, 1.0, n_off), rng.uniform(-0.7, 0.7, n_off), rng.uniform(1.5, 2.5, n_off)]
    return np.vstack([floor, off]), n_floor


def _project(X, t):
    """Frame t of a camera that slides 1 cm a frame sideways and turns 0.2 degrees a frame."""
    a = np.radians(0.2 * t)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    cam = (X - [0.01 * t, 0, 0]) @ R.T
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def _run(noise_px: float, frames: int = 30, hide_from: int = 20, seed: int = 0):
    """Feed the model the pinned points of each frame (the off-floor ones hidden from ``hide_from``);
    returns (error with the parallax, error of the map alone) of the hidden points in the last frame."""
    rng = np.random.default_rng(seed)
    X, n_floor = _scene(rng)
    q = _project(X, 0)
    par = Parallax(len(X))
    for t in range(1, frames):
        p = _project(X, t) + rng.normal(0, noise_px, (len(X), 2))
        pinned = np.arange(len(X)) if t < hide_from else np.arange(n_floor)
        H, _ = cv2.findHomography(q[:n_floor], p[:n_floor], 0)  # the floor's map, as the static layer's
        par.update(t, H, q, p, pinned)
    hidden = np.arange(n_floor, len(X))
    truth = _project(X, frames - 1)[hidden]
    base = cv2.perspectiveTransform(q[None, hidden], H)[0]
    with_parallax = base + par.shift(H, q, hidden)
    return np.linalg.norm(with_parallax - truth, axis=1), np.linalg.norm(base - truth, axis=1)


def test_a_hidden_point_off_the_plane_is_placed_by_its_own_parallax():
    err, err_map = _run(noise_px=0.1)
    # The off-floor points end 14 px (median) off the floor's map; their parallax, learned over
    # the 19 frames they were pinned and carried 10 frames with the floor's points alone, puts
    # them 0.18 px off (0.12 px without noise, 0.68 px at 0.3 px noise).
    assert np.median(err_map) > 3.0
    assert np.median(err) < 0.3 and np.percentile(err, 90) < 0.6


def test_residuals_that_are_not_parallax_give_none():
    """Noise of a few pixels, different in each frame (a rolling shutter, false pins), is not
    a point's depth: no point gets a parallax, and the map alone places it."""
    rng = np.random.default_rng(1)
    X, n_floor = _scene(rng)
    q = _project(X, 0)
    par = Parallax(len(X))
    for t in range(1, 30):
        p = _project(X, 0) + rng.normal(0, 1.5, (len(X), 2))  # a camera at rest, jittered pins
        H, _ = cv2.findHomography(q, p, 0)
        par.update(t, H, q, p, np.arange(len(X)))
        assert np.all(par.shift(H, q, np.arange(len(X))) == 0)
