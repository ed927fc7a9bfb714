"""Geometry, textures, camera paths and object motion of the synthetic tabletop scene.

World frame: x right, y away from the default camera, z up, metres; the table top (the room's
floor) is the plane z = 0. Cameras follow the project's conventions (OpenCV axes, ``cam_from_world``
4x4). The geometry is fixed; ``SceneSpec.seed`` only changes the textures.

Every surface is a face of an oriented box: the room is a closed box seen from the inside (floor,
walls, ceiling), so every ray hits something; two static boxes and one moving box stand on the
table. Face ``f`` of box ``b`` is ``b * 6 + 2 * axis + side`` where ``axis`` is the box-local axis
of the face normal and ``side`` is 1 for the ``+half`` face.

Harder variants for trackers (all off by default, so existing scenes render bit for bit): ``turn_deg``
yaws the moving box while it slides, ``plain`` makes the walls, the ceiling, one static box and the
moving box's top texture-poor (a flat colour with sub-grey-level shading), and ``occluder`` sweeps a
tall pole (box :data:`OCCLUDER`) between the camera and the table during a frame interval.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

TEXEL_M = 0.004  # texture scale: metres per texel
TEX_SIZE = 256  # texels per side; textures tile (wrap) beyond that
TABLE_CENTRE = np.array([0.0, 0.15, 0.0])
LIGHT = np.array([0.35, -0.6, 1.0]) / np.linalg.norm([0.35, -0.6, 1.0])  # towards the light
MOVING = 3  # index of the moving box in :func:`scene_boxes`
MOVE_STEP = np.array([0.2, 0.0, 0.0])  # displacement per motion interval, alternating sign
MOVE_LIFT = 0.03  # peak lift (m) during a motion; back on the table at the end
OCCLUDER = 4  # index of the occluding pole (present only with ``SceneSpec.occluder``)
OCCLUDER_HALF = np.array([0.06, 0.03, 0.5])  # pole half extents (m): 12 cm wide, 1 m tall
OCCLUDER_PATH = ((-0.75, -0.45, 0.5), (0.75, -0.45, 0.5))  # pole centre at the interval's ends
OCCLUDER_PARK = (3.0, -0.45, 0.5)  # outside the room (never the nearest hit) before and after


@dataclass
class SceneSpec:
    """What to render. See :func:`traceforge.synthetic.render.render`."""

    width: int = 320
    height: int = 240
    n_frames: int = 40
    fps: float = 30.0
    fov_deg: float = 60.0  # horizontal; fx = fy, principal point at the image centre
    camera: str = "orbit"  # "orbit", "static", "rotate" (pure rotation), "pan" (sideways)
    # Half-open frame intervals [a, b): frame t differs from frame t-1 in the box pose iff a <= t < b.
    object_motion: list[tuple[int, int]] = field(default_factory=lambda: [(10, 30)])
    seed: int = 0
    blank: bool = False  # every face one flat colour (only per-face shading differs)
    # Centre of this camera in the path's camera frame (m): (0.025, 0, 0) renders what a second
    # camera 2.5 cm to the right on the same rig sees, e.g. the depth camera of an RGB-D sensor.
    rig_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turn_deg: float = 0.0  # yaw of the moving box over each motion interval (alternating sign)
    plain: bool = False  # texture-poor walls, ceiling, static box 2 and the moving box's top
    # Half-open frame interval [a, b) over which the pole sweeps left to right in front of the table.
    occluder: tuple[int, int] | None = None


@dataclass(frozen=True)
class Box:
    """An oriented box. ``half`` (3,) half extents (m); ``world_from_box`` (4, 4) rest pose;
    ``inside`` True for the room (rays start inside it and hit its far side)."""

    half: np.ndarray
    world_from_box: np.ndarray
    inside: bool = False


def _pose(yaw_deg: float, xyz) -> np.ndarray:
    """world_from_box: rotation about world z by ``yaw_deg``, then translation ``xyz``."""
    a = np.radians(yaw_deg)
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
    m[:3, 3] = xyz
    return m


def scene_boxes(spec: SceneSpec | None = None) -> list[Box]:
    """Room, two static boxes, then the moving box (index :data:`MOVING`) at its rest pose, then the
    occluding pole (index :data:`OCCLUDER`, parked) when ``spec.occluder`` is set."""
    lo, hi = np.array([-1.6, -1.8, 0.0]), np.array([1.6, 1.4, 2.2])
    boxes = [Box((hi - lo) / 2, _pose(0.0, (hi + lo) / 2), inside=True)]
    for yaw, xy, size in [(25.0, (-0.5, 0.4), (0.25, 0.2, 0.3)), (-15.0, (0.45, 0.5), (0.18, 0.2, 0.22))]:
        half = np.array(size) / 2
        boxes.append(Box(half, _pose(yaw, (*xy, half[2]))))
    half = np.array([0.24, 0.22, 0.18]) / 2
    boxes.append(Box(half, _pose(10.0, (-MOVE_STEP[0] / 2, -0.2, half[2]))))
    if spec is not None and spec.occluder is not None:
        boxes.append(Box(OCCLUDER_HALF, _pose(0.0, OCCLUDER_PARK)))
    return boxes


def occluder_poses(spec: SceneSpec) -> np.ndarray | None:
    """(T, 4, 4) world_from_box of the pole: a constant-speed sweep over ``spec.occluder``, parked
    outside the room before and after; None without an occluder."""
    if spec.occluder is None:
        return None
    a, b = spec.occluder
    poses = np.repeat(_pose(0.0, OCCLUDER_PARK)[None], spec.n_frames, axis=0)
    lo, hi = np.array(OCCLUDER_PATH)
    for t in range(max(a, 0), min(b, spec.n_frames)):
        s = (t - a) / max(b - a - 1, 1)
        poses[t, :3, 3] = lo + s * (hi - lo)
    return poses


def moving_box_poses(spec: SceneSpec) -> np.ndarray:
    """(T, 4, 4) world_from_box of the moving box: eased translation by ``+-MOVE_STEP`` per
    interval (alternating, so it stays in view) with a small lift, still outside the intervals."""
    t = np.arange(spec.n_frames, dtype=np.float64)
    offset = np.zeros((spec.n_frames, 3))
    yaw = np.zeros(spec.n_frames)
    for k, (a, b) in enumerate(spec.object_motion):
        if b <= a:
            continue
        s = np.clip((t - a + 1) / (b - a), 0.0, 1.0)
        e = s * s * (3 - 2 * s)  # smoothstep: zero velocity at both ends
        offset += e[:, None] * MOVE_STEP * (1 if k % 2 == 0 else -1)
        offset[:, 2] += MOVE_LIFT * np.sin(np.pi * e)
        yaw += np.radians(spec.turn_deg) * e * (1 if k % 2 == 0 else -1)
    poses = np.repeat(scene_boxes()[MOVING].world_from_box[None], spec.n_frames, axis=0)
    poses[:, :3, 3] += offset
    if spec.turn_deg:  # about the box's own vertical axis (its centre stays on the path)
        poses[:, :3, :3] = np.stack([_rot(2, a) for a in yaw]) @ poses[:, :3, :3]
    return poses


def intrinsics(spec: SceneSpec) -> np.ndarray:
    """(3, 3) K: the horizontal FOV spans the full width (pixel edges at -0.5 and W-0.5)."""
    f = spec.width / 2 / np.tan(np.radians(spec.fov_deg) / 2)
    return np.array([[f, 0, (spec.width - 1) / 2], [0, f, (spec.height - 1) / 2], [0, 0, 1.0]])


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """cam_from_world (4, 4) of a camera at ``centre`` whose optical axis points at ``target``."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # OpenCV: y points down in the image
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, z])
    m[:3, 3] = -m[:3, :3] @ centre
    return m


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def camera_poses(spec: SceneSpec) -> np.ndarray:
    """(T, 4, 4) cam_from_world. Paths are normalised to the clip: s runs 0..1 over the frames."""
    out = _path_poses(spec)
    out[:, :3, 3] -= np.asarray(spec.rig_offset, dtype=np.float64)  # p_this = p_path_cam - offset
    return out


def _path_poses(spec: SceneSpec) -> np.ndarray:
    n = spec.n_frames
    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(n)
    target = TABLE_CENTRE + [0.0, 0.0, 0.05]
    radius, height = 1.3, 0.85
    mid = target + [0.0, -radius, height]
    base = look_at(mid, target)
    if spec.camera == "static":
        return np.repeat(base[None], n, axis=0)
    if spec.camera == "orbit":  # ~24 deg arc at 1.3 m radius: ~0.55 m of translation
        phi = -np.pi / 2 + np.radians(24.0) * (s - 0.5)
        out = []
        for p, si in zip(phi, s):
            c = target + [radius * np.cos(p), radius * np.sin(p), height + 0.06 * np.sin(np.pi * si)]
            out.append(look_at(c, target))
        return np.stack(out)
    out = np.repeat(base[None], n, axis=0)
    if spec.camera == "pan":  # 0.4 m sideways along world x, orientation fixed
        for m, si in zip(out, s):
            m[:3, 3] = -m[:3, :3] @ (mid + [0.4 * (si - 0.5), 0.0, 0.0])
        return out
    if spec.camera == "rotate":  # about the camera centre: rotate the camera frame only
        for m, si in zip(out, s):
            r = _rot(1, np.radians(8.0) * np.sin(2 * np.pi * si)) @ _rot(0, np.radians(3.0) * np.sin(np.pi * si))
            m[:3, :] = r @ m[:3, :]
        return out
    raise ValueError(f"unknown camera mode {spec.camera!r}")


def _plain_texture(rng: np.random.Generator) -> np.ndarray:
    """(S, S, 3) float32: a flat colour with a smooth ramp of under one grey level, i.e. what a
    painted wall or a cabinet front gives a tracker (nothing to lock onto)."""
    base = rng.uniform(0.45, 0.85, 3).astype(np.float32)
    ramp = np.linspace(-0.002, 0.002, TEX_SIZE, dtype=np.float32)
    return np.clip(base[None, None] + ramp[None, :, None] + ramp[:, None, None], 0.0, 1.0)


def _is_plain(spec: SceneSpec, b: int, axis: int, side: int) -> bool:
    """Faces that ``spec.plain`` makes texture-poor: the room's walls and ceiling (not the table top),
    every face of static box 2, and the moving box's top."""
    if not spec.plain:
        return False
    if b == 0:
        return not (axis == 2 and side == 0)
    return b == 2 or (b == MOVING and axis == 2 and side == 1)


def _texture(rng: np.random.Generator) -> np.ndarray:
    """(S, S, 3) float32 in [0, 1]: multi-scale smooth noise plus blobs, bars and stripes (corners
    for Lucas-Kanade). The noise wraps, so tiling it leaves seams only where shapes are cut."""
    n, pad = TEX_SIZE, 24
    raw = np.pad(rng.uniform(0, 1, (n, n, 3)).astype(np.float32), ((pad, pad), (pad, pad), (0, 0)), mode="wrap")
    fine, coarse = (cv2.GaussianBlur(raw, (0, 0), sg)[pad:-pad, pad:-pad] for sg in (1.5, 6.0))
    noise = sum((x - x.mean()) / (x.std() + 1e-6) for x in (fine, coarse)) / 2
    grey = noise.mean(axis=2, keepdims=True)
    img = rng.uniform(0.3, 0.8, 3).astype(np.float32) * (1 + 0.35 * grey) + 0.06 * (noise - grey)
    img = np.ascontiguousarray(img, dtype=np.float32)
    for _ in range(rng.integers(8, 13)):
        cv2.circle(img, tuple(int(v) for v in rng.integers(0, n, 2)), int(rng.integers(5, 20)),
                   tuple(float(v) for v in rng.uniform(0, 1, 3)), -1, cv2.LINE_AA)
    for _ in range(rng.integers(6, 10)):
        p = rng.integers(0, n, 2)
        q = p + rng.integers(8, 40, 2)
        cv2.rectangle(img, tuple(int(v) for v in p), tuple(int(v) for v in q),
                      tuple(float(v) for v in rng.uniform(0, 1, 3)), -1, cv2.LINE_AA)
    for _ in range(2):
        p, q = rng.integers(0, n, 2), rng.integers(0, n, 2)
        cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in q),
                 tuple(float(v) for v in rng.uniform(0, 1, 3)), int(rng.integers(2, 6)), cv2.LINE_AA)
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.6), 0.0, 1.0)


def face_textures(spec: SceneSpec, boxes: list[Box]) -> np.ndarray:
    """(6 * len(boxes), S, S, 3) float32 in [0, 1], per-face shading (fixed directional light,
    the boxes only translate) baked in. Each face has its own seed."""
    out = np.empty((6 * len(boxes), TEX_SIZE, TEX_SIZE, 3), np.float32)
    for b, box in enumerate(boxes):
        for axis in range(3):
            for side in range(2):
                f = 6 * b + 2 * axis + side
                normal = box.world_from_box[:3, axis] * (1 if side else -1) * (-1 if box.inside else 1)
                shade = 0.55 + 0.45 * max(0.0, float(normal @ LIGHT))
                if spec.blank:
                    out[f] = np.float32(0.7) * shade
                elif _is_plain(spec, b, axis, side):
                    out[f] = _plain_texture(np.random.default_rng([spec.seed, f])) * shade
                else:
                    out[f] = _texture(np.random.default_rng([spec.seed, f])) * shade
    return out
