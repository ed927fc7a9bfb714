"""Motion layers (traceforge.tracking._layers) on exact point sets: a static scene seen by a turning
camera and a box sliding on its own."""

from __future__ import annotations

import numpy as np

from traceforge.tracking import _layers


def _scene(t: int, n_bg: int = 60, n_box: int = 16, seed: int = 0):
    rng = np.random.default_rng(seed)
    q_bg = rng.uniform([0, 0], [320, 240], (n_bg, 2))
    q_box = rng.uniform([200, 150], [240, 190], (n_box, 2))
    q = np.concatenate([q_bg, q_box]).astype(np.float32)
    cam = np.array([[1, 0.002 * t, 1.5 * t], [-0.002 * t, 1, 0.5 * t], [0, 0, 1]])  # camera pan + roll
    box = np.array([[1, 0, -4.0 * t], [0, 1, 1.0 * t], [0, 0, 1]]) @ cam  # the box slides on its own
    p = np.concatenate([_layers.apply(cam, q_bg), _layers.apply(box, q_box)])
    return q, p, cam, box, n_bg


def test_a_box_that_moves_on_its_own_gets_its_own_layer_and_is_carried_while_hidden():
    q, _, _, _, n_bg = _scene(0)
    lay = _layers.Layers(len(q), outlier_px=3.0)
    everyone = np.arange(len(q))
    for t in range(1, 8):
        _, p, cam, box, _ = _scene(t)
        lay.fit(t, q, p, everyone)
    assert len(set(lay.label[:n_bg])) == 1 and len(set(lay.label[n_bg:])) == 1
    bg, bx = lay.label[0], lay.label[n_bg]
    assert bg != bx
    # The box is hidden for three frames: its layer goes on at constant velocity, exactly here.
    for t in range(8, 11):
        _, p, cam, box, _ = _scene(t)
        lay.fit(t, q, p, everyone[:n_bg])
        assert np.allclose(_layers.apply(lay.homography(int(bg), t), q[:n_bg]), p[:n_bg], atol=1e-3)
        pred = _layers.apply(lay.homography(int(bx), t), q[n_bg:])
        assert np.abs(pred - p[n_bg:]).max() < 0.05
    assert int(bx) not in lay.now and int(bg) in lay.strong


def test_parallax_of_a_static_scene_does_not_split_it():
    """Points a few pixels off one homography (depth, rolling shutter) stay one layer."""
    q, p, _, _, n_bg = _scene(5, n_box=0)
    rng = np.random.default_rng(1)
    lay = _layers.Layers(len(q), outlier_px=3.0)
    p = p + rng.uniform(-4, 4, p.shape).astype(np.float32) * (np.arange(len(q)) % 3 == 0)[:, None]
    lay.fit(5, q, p, np.arange(len(q)))
    assert set(lay.label) == {0}


def test_a_point_leaves_its_layer_for_the_flow_only_when_two_frames_agree():
    """A texture-poor box point whose flow says "background" for one frame (an occluder's edge drags
    the flow) stays with the box; two frames in a row move it."""
    q, _, _, _, n_bg = _scene(0)
    lay = _layers.Layers(len(q), outlier_px=3.0)
    everyone = np.arange(len(q))
    for t in range(1, 6):
        lay.fit(t, q, _scene(t)[1], everyone)
    bg, bx = int(lay.label[0]), int(lay.label[n_bg])
    k = np.array([n_bg])  # one box point, not pinned: it follows the flow
    for t, flow_says, expect in ((6, "background", bx), (7, "box", bx), (8, "background", bx), (9, "background", bg)):
        _, p, cam, box, _ = _scene(t)
        lay.fit(t, q, p, everyone[everyone != n_bg])
        flow_pos = _layers.apply(cam if flow_says == "background" else box, q[k])
        lay.follow_flow(k, q, flow_pos, t)
        assert lay.label[n_bg] == expect, (t, flow_says)


def test_feature_homography_recovers_a_known_warp_and_refuses_unrelated_frames():
    """The re-anchoring map of a grid's static layer: ORB features of a frame matched to the same
    frame warped by a known homography give that homography back to a fraction of a pixel; two
    unrelated frames give none."""
    import cv2

    from traceforge.tracking._frames import FrameStore
    from traceforge.types import Chunk, Clip

    def texture(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
        return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)

    base, other = texture(4), texture(5)
    H = np.array([[0.98, 0.05, 6.0], [-0.04, 1.01, -4.0], [2e-5, -1e-5, 1.0]])
    warped = cv2.warpPerspective(base, H, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    rgb = np.stack([np.repeat(f[..., None], 3, -1) for f in (base, warped, other)])
    clip = Clip(chunk=Chunk(0, 0, 3), frames=rgb, depth=None, indices=np.arange(3), fps=30.0)
    fs = FrameStore(clip, 1.0, 0.5, "fast")
    got = _layers.feature_homography(*fs.features(0), *fs.features(1), 3.0, 30)
    assert got is not None
    x = np.array([[40.0, 30.0], [280.0, 30.0], [160.0, 120.0], [40.0, 210.0], [280.0, 210.0]])
    assert np.abs(_layers.apply(got, x) - _layers.apply(H, x)).max() < 1.0
    assert _layers.feature_homography(*fs.features(0), *fs.features(2), 3.0, 30) is None
