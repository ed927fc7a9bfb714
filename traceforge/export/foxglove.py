"""Export one output folder ``OUT/<video_id>`` to an MCAP file that Foxglove opens.

Messages use the official Foxglove schemas, protobuf-encoded (``foxglove-schemas-protobuf`` +
``mcap-protobuf-support``; both imported inside the function). Topics:

| topic | schema | when |
|---|---|---|
| ``/tf`` | ``foxglove.FrameTransform`` ``world`` -> ``ref_camera`` | each chunk start |
| ``/camera/image`` | ``foxglove.CompressedImage`` (the stored JPEG, unchanged) | each chunk start |
| ``/camera/calibration`` | ``foxglove.CameraCalibration`` (K, plumb_bob, zero distortion) | each chunk start, when K is known |
| ``/depth/points`` | ``foxglove.PointCloud`` (x, y, z float32 + red, green, blue, alpha uint8) in ``ref_camera`` | each chunk start, when a depth PNG exists |
| ``/traces`` | ``foxglove.SceneUpdate``: one ``SceneEntity`` (id = triplet key) of ``LINE_STRIP`` lines | every trace step of a 3D chunk |

What is shown: each chunk's FIRST triplet (with quality filters, its first triplet they keep; a chunk
with none is left out) (reference frame = the chunk's start, trace over the whole
chunk). A chunk's other triplets (one per query frame) overlap it in time and each lives in its own
reference camera, so playing them on one timeline would interleave unrelated frames; they are in the
output folder and the archive. Only each triplet's reference frame is stored, so the image and the
point cloud are published once per chunk at its start. Each chunk's reference camera is its own world frame (chunks are not
registered to each other), so every chunk is shown in the same ``ref_camera`` frame; ``/tf`` turns
OpenCV camera axes (x right, y down, z forward) into a z-up ``world`` (x forward, y left, z up).

Time: chunk ``[a, b)`` starts at ``a / fps`` seconds. Step i of the trace is published at
``(a + retime.t[i]) / fps`` (the fractional source time the retimed step was sampled at), or at
``a/fps + i * dt`` with ``dt = (b - a - 1) / fps / (steps - 1)`` when ``retime.t`` is missing. The
update at step i holds, for every point, the strips of its valid steps 0..i (a gap in validity
breaks a strip), vertex colours turbo on Z, so the traces grow over time. At the next chunk's start
the previous chunk's entity is deleted. 2D chunks publish the image only (they have no 3D trace).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..schema import TripletMeta, read_manifest

import cv2
import numpy as np

FRAME_WORLD = "world"
FRAME_CAMERA = "ref_camera"
TOPICS = {"tf": "/tf", "image": "/camera/image", "calibration": "/camera/calibration",
          "points": "/depth/points", "traces": "/traces"}
# world_from_camera rotation: camera z (forward) -> world x, camera x (right) -> world -y,
# camera y (down) -> world -z. As a quaternion (x, y, z, w).
_QUAT_WORLD_FROM_CV = (-0.5, 0.5, -0.5, 0.5)


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def _ts(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def step_times_ns(meta: dict, n_steps: int) -> list[int]:
    """Publication time of each trace step (see module docstring)."""
    fps = float(meta.get("fps") or 30.0)
    a, b = meta["frames"]
    t = (meta.get("retime") or {}).get("t")
    if t is not None and len(t) == n_steps and all(np.isfinite(t)):
        return [_ns((a + float(x)) / fps) for x in t]
    dt = (b - a - 1) / fps / max(n_steps - 1, 1)
    return [_ns(a / fps + i * dt) for i in range(n_steps)]


def depth_points(depth_mm: np.ndarray, rgb: np.ndarray | None, K, stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every ``stride``-th pixel with depth > 0: (M, 3) float32 metres, (M, 3) uint8 RGB."""
    from ..geometry import lift

    H, W = depth_mm.shape
    vv, uu = np.mgrid[0:H:stride, 0:W:stride]
    z = depth_mm[vv, uu].astype(np.float64) / 1000.0
    m = z > 0
    uv = np.stack([uu[m], vv[m]], -1).astype(np.float64)
    xyz = lift(uv, z[m], np.asarray(K, np.float64)).astype(np.float32)
    if rgb is not None and rgb.shape[:2] == (H, W):
        col = rgb[vv[m], uu[m]].astype(np.uint8)
    else:
        col = np.full((len(xyz), 3), 200, np.uint8)
    return xyz, col


def _turbo_rgba(z: np.ndarray, lo: float, hi: float) -> np.ndarray:
    from ..preview import _turbo

    return _turbo(z, lo, hi).astype(np.float64) / 255.0


def _shown_triplet(folder: Path, keys: list[str], filters) -> tuple[str, dict] | None:
    """The chunk's first triplet (see the module docstring) that ``filters`` keeps, with its JSON."""
    for key in keys:
        meta = TripletMeta.model_validate(json.loads((folder / f"{key}.json").read_text())).model_dump()
        if filters is None or filters.check(folder, key, meta) is None:
            return key, meta
    return None


def export_foxglove(folder: Path | str, out: Path | str, point_stride: int = 2, line_thickness: float = 0.003,
                    filters=None) -> dict:
    """Write ``out`` (.mcap) from ``folder`` (``OUT/<video_id>``); returns message counts per topic.
    ``filters`` (:class:`~traceforge.export.filters.Filters`) picks which triplet shows each chunk."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from mcap_protobuf.writer import Writer

    folder = Path(folder)
    manifest = read_manifest(folder) or {}
    if manifest.get("status") == "done" and "triplets" not in manifest:
        raise ValueError(f"{folder}: not a storage-contract v2/v3 output (re-run `traceforge process`)")
    if manifest.get("status") != "done":
        raise ValueError(f"{folder}: not a completed output (status {manifest.get('status')!r})")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    counts = {t: 0 for t in TOPICS.values()}
    identity = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))
    f32, u8 = PackedElementField.NumericType.FLOAT32, PackedElementField.NumericType.UINT8
    fields = [PackedElementField(name="x", offset=0, type=f32), PackedElementField(name="y", offset=4, type=f32),
              PackedElementField(name="z", offset=8, type=f32), PackedElementField(name="red", offset=12, type=u8),
              PackedElementField(name="green", offset=13, type=u8), PackedElementField(name="blue", offset=14, type=u8),
              PackedElementField(name="alpha", offset=15, type=u8)]
    tmp = out.with_name(f".{out.name}.tmp")
    with open(tmp, "wb") as fh:
        w = Writer(fh)

        def put(topic: str, msg, ns: int) -> None:
            w.write_message(topic=topic, message=msg, log_time=ns, publish_time=ns)
            counts[topic] += 1

        prev_entity = None
        for ch in manifest["chunks"]:
            picked = _shown_triplet(folder, ch["triplets"], filters)
            if picked is None:
                continue
            key, meta = picked
            fps = float(meta.get("fps") or 30.0)
            t0 = _ns(meta["frames"][0] / fps)
            put(TOPICS["tf"], FrameTransform(
                timestamp=_ts(t0), parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_CAMERA,
                translation=Vector3(x=0, y=0, z=0), rotation=Quaternion(
                    x=_QUAT_WORLD_FROM_CV[0], y=_QUAT_WORLD_FROM_CV[1], z=_QUAT_WORLD_FROM_CV[2],
                    w=_QUAT_WORLD_FROM_CV[3])), t0)
            if prev_entity is not None:
                put(TOPICS["traces"], SceneUpdate(deletions=[SceneEntityDeletion(
                    timestamp=_ts(t0), type=SceneEntityDeletion.Type.MATCHING_ID, id=prev_entity)]), t0)
                prev_entity = None
            jpg = (folder / f"{key}.rgb.jpg").read_bytes()
            put(TOPICS["image"], CompressedImage(timestamp=_ts(t0), frame_id=FRAME_CAMERA, data=jpg, format="jpeg"), t0)
            K = meta.get("K")
            W, H = meta["image_size"]
            if K is not None:
                Kf = [float(v) for v in np.asarray(K, np.float64).ravel()]
                P = [Kf[0], Kf[1], Kf[2], 0.0, Kf[3], Kf[4], Kf[5], 0.0, Kf[6], Kf[7], Kf[8], 0.0]
                put(TOPICS["calibration"], CameraCalibration(
                    timestamp=_ts(t0), frame_id=FRAME_CAMERA, width=int(W), height=int(H),
                    distortion_model="plumb_bob", D=[0.0] * 5, K=Kf,
                    R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], P=P), t0)
            dpath = folder / f"{key}.depth.png"
            if K is not None and dpath.exists():
                depth = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
                bgr = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr is not None else None
                xyz, col = depth_points(depth, rgb, K, point_stride)
                rec = np.zeros(len(xyz), dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
                rec["xyz"] = xyz
                rec["rgba"][:, :3] = col
                rec["rgba"][:, 3] = 255
                put(TOPICS["points"], PointCloud(timestamp=_ts(t0), frame_id=FRAME_CAMERA, pose=identity,
                                                 point_stride=16, fields=fields, data=rec.tobytes()), t0)
            if meta.get("mode") != "3d" or K is None:
                continue
            trace = np.load(folder / f"{key}.trace.npy")
            valid = np.load(folder / f"{key}.valid.npy")
            from ..preview import depth_range, trace_xyz

            xyz = trace_xyz(trace, valid, K)
            ok = np.all(np.isfinite(xyz), -1)
            if not ok.any():
                continue
            lo, hi = depth_range(xyz[..., 2][ok])
            rgba = _turbo_rgba(xyz[..., 2].ravel(), lo, hi).reshape(xyz.shape[0], xyz.shape[1], 3)
            times = step_times_ns(meta, xyz.shape[1])
            for i, ns in enumerate(times):
                lines = []
                for k in range(xyz.shape[0]):
                    idx = np.flatnonzero(ok[k, : i + 1])
                    if idx.size < 2:
                        continue
                    runs = np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1)
                    for r in runs:
                        if r.size < 2:
                            continue
                        lines.append(LinePrimitive(
                            type=LinePrimitive.Type.LINE_STRIP, pose=identity, thickness=line_thickness,
                            scale_invariant=False,
                            points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in xyz[k, r]],
                            color=Color(r=1, g=1, b=1, a=1),
                            colors=[Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=1.0) for c in rgba[k, r]]))
                ent = SceneEntity(timestamp=_ts(ns), frame_id=FRAME_CAMERA, id=key, frame_locked=True,
                                  lines=lines)
                put(TOPICS["traces"], SceneUpdate(entities=[ent]), ns)
            prev_entity = key
        w.finish()
    tmp.replace(out)
    return counts
