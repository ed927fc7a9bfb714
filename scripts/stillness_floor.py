"""The stillness a static RGB-D recording allows: exact tracks, the ground truth's motion, our depth.

The stillness figure of ``tests/test_real_tum_rpy.py`` is each trace point's drift at its last valid
frame over its depth. Here every part a pipeline could get wrong is taken from the ground truth, so
what is left is the recording's own consistency:

* the camera motion from each chunk's first frame is the motion capture's (optionally re-timed by
  ``--shift-ms``: the poses interpolated that much after each colour stamp);
* the reference grid is lifted with depth read the sensor backend's way (depth at its own time,
  rolling shutter, no depth at depth edges), the velocities taken from the ground truth;
* each grid point is projected into every frame through that motion (with the rolling shutter of
  ``camera.rolling_shutter_s``): an exact track, as long as it stays in the image;
* depth is read there the same way, and the tracks are lifted into the reference camera by the
  pipeline's own lift (depth continuity check included).

Per chunk it prints the median and 90th percentile of the drift, scored as the test scores the
pipeline (:func:`traceforge.evaluate.stillness`), over a sweep of the ground truth's timing, of
the depth camera's readout and of a constant extra depth-time offset (``--depth-offset-ms``, added
to every depth stamp). The poses are the ground truth and the tracks exact, so what drifts is the
disagreement of the recording's depth with its motion capture.

    .venv/bin/python scripts/stillness_floor.py ../shared/data/real/tum_fr1_rpy
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from traceforge import geometry as geo
from traceforge.assemble import lift_stage
from traceforge.camera import _timing
from traceforge.camera.sensor import Motion, SensorBackend, lift_points
from traceforge.config import Config
from traceforge.evaluate import read_pose_file, stillness
from traceforge.io import open_source
from traceforge.io.tum import associate
from traceforge.types import Cameras, Chunk, Clip, Tracks


def shifted_poses(times: np.ndarray, world_from_cam: np.ndarray, shift_s: float) -> np.ndarray:
    """Per-frame poses interpolated ``shift_s`` after each frame's stamp (rotation along the
    step's rotation vector, translation linearly; clamped to the first and last step)."""
    if shift_s == 0:
        return world_from_cam
    out = world_from_cam.copy()
    for f, tq in enumerate(times + shift_s):
        j = int(np.clip(np.searchsorted(times, tq) - 1, 0, len(times) - 2))
        a = (tq - times[j]) / (times[j + 1] - times[j])
        step = world_from_cam[j + 1] @ geo.invert(world_from_cam[j])
        out[f] = geo.se3(geo.rotation_from_rotvec(a * geo.rotvec(step[:3, :3])), np.zeros(3)) @ world_from_cam[j]
        out[f][:3, 3] = (1 - a) * world_from_cam[j][:3, 3] + a * world_from_cam[j + 1][:3, 3]
    return out


def observe(p_mid: np.ndarray, w: np.ndarray, K: np.ndarray, H: int, readout_s: float) -> np.ndarray:
    """Middle-row camera points (N, 3) -> the pixels (N, 2) a rolling-shutter camera turning at ``w``
    sees them at: row v is seen ``row_offsets(v)`` after the middle row (a fixed point on the row)."""
    uv = geo.project(p_mid, K)[:, :2]
    for _ in range(4):
        s = _timing.row_offsets(uv[:, 1], H, readout_s)
        uv = geo.project(geo.rotate(w[None] * s[:, None], p_mid), K)[:, :2]
    return uv


def chunk_floor(clip: Clip, K: np.ndarray, cam_from_ref: np.ndarray, cfg: Config, offset_s: float,
                grid: int = 20) -> np.ndarray:
    """Stillness drift (n,) of the reference grid's exact tracks, lifted by the pipeline's own lift
    (:func:`traceforge.assemble.lift_stage`: depth continuity included) with the ground truth's poses
    and the sensor backend's depth reading, scored as the real-data test scores (``evaluate.stillness``)."""
    c = cfg.camera
    T, H, W = clip.frames.shape[:3]
    tc, td = _timing.frame_times(clip)
    w, v = _timing.velocities(cam_from_ref, tc)
    motion = Motion(w=w, v=v, depth_dt=td - tc + offset_s, readout_s=c.rolling_shutter_s,
                    depth_readout_s=c.depth_rolling_shutter_s)
    q = geo.grid_points(W, H, grid).astype(np.float64)
    p0 = lift_points(clip.depth[0], q, K, c, motion, 0)
    uv = np.full((T, len(q), 2), np.nan, np.float32)
    for t in range(T):
        uv[t] = observe(geo.transform(cam_from_ref[t], p0), w[t], K, H, c.rolling_shutter_s)
    uv[0] = q  # frame 0 holds the query pixels exactly, as a tracker's output does (p0 is NaN without depth)
    tracks = Tracks(uv=uv, vis=np.all((uv >= 0) & (uv <= [W - 1, H - 1]), -1))
    backend = SensorBackend(cfg)
    cams = Cameras(ok=True, K=K, cam_from_ref=cam_from_ref, depth=clip.depth, scale="metric",
                   point_depth=backend.point_depth(clip, tracks, K, motion), row_rotvec=w * c.rolling_shutter_s / 2)
    mode, uvz, valid, reason, _ = lift_stage(tracks, cams, cfg)
    if mode != "3d":
        raise SystemExit(f"chunk {clip.chunk.start}: no 3D trace ({reason})")
    return stillness(uvz, valid, K)


def load_clips(folder: Path, window: int) -> tuple[list[Clip], np.ndarray, np.ndarray]:
    """The recording as ``window``-frame chunks (a last one of at least half a window), K, and the
    absolute colour stamps of the frames read (after the reader's association)."""
    src = open_source(folder)
    try:
        frames, K, fps = list(src.frames()), src.info.K, src.info.fps
        stamps = np.asarray(src.info.extra.get("timestamps", []), np.float64)
    finally:
        src.close()
    if K is None or frames[0].depth is None or len(stamps) != len(frames):
        raise SystemExit(f"{folder}: needs a TUM RGB-D folder with depth and intrinsics")
    clips = []
    for a in range(0, len(frames) - window // 2, window):
        fr = frames[a:a + window]
        clips.append(Clip(chunk=Chunk(len(clips), a, a + len(fr)), frames=np.stack([f.rgb for f in fr]),
                          depth=np.stack([f.depth for f in fr]), indices=np.arange(a, a + len(fr)), fps=fps,
                          times=np.array([f.time for f in fr]),
                          depth_times=np.array([f.time if f.depth_time is None else f.depth_time for f in fr])))
    return clips, K, stamps


def ground_truth(folder: Path, stamps: np.ndarray) -> np.ndarray:
    """``world_from_cam`` (N, 4, 4) at each colour stamp, from ``groundtruth_per_frame_corrected.txt``
    where it exists, else ``groundtruth.txt``: a pose within 1 ms of every stamp is needed."""
    for name in ("groundtruth_per_frame_corrected.txt", "groundtruth.txt"):
        if (folder / name).is_file():
            times, poses = read_pose_file(folder / name)
            i = associate(stamps, times, max_dt=1e-3)
            if np.all(i >= 0):
                return poses[i]
    raise SystemExit(f"{folder}: no ground-truth file with a pose at every colour frame's stamp")


def sweep(folder: Path, window: int = 48, shifts_ms=(0.0,), depth_readouts_ms=(30.0,), offsets_ms=(0.0,),
          readout_ms: float = 30.0) -> list[dict]:
    """Per timing setting: the stillness drift of every chunk (see :func:`chunk_floor`)."""
    clips, K, stamps = load_clips(folder, window)
    gt = ground_truth(folder, stamps)
    rows = []
    for shift in shifts_ms:
        world_from_cam = shifted_poses(stamps, gt, shift / 1000)
        for drs in depth_readouts_ms:
            cfg = Config()
            cfg.camera = dataclasses.replace(cfg.camera, rolling_shutter_s=readout_ms / 1000,
                                             depth_rolling_shutter_s=drs / 1000)
            for off in offsets_ms:
                drift = []
                for clip in clips:
                    cam_from_world = geo.invert(world_from_cam[clip.indices])
                    drift.append(chunk_floor(clip, K, cam_from_world @ geo.invert(cam_from_world[0]), cfg, off / 1000))
                rows.append({"shift_ms": shift, "depth_readout_ms": drs, "offset_ms": off,
                             "chunks": [(c.chunk.start, c.chunk.end) for c in clips], "drift": drift})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a TUM RGB-D folder with one ground-truth pose per colour frame")
    ap.add_argument("--window", type=int, default=48, help="chunk length, frames")
    ap.add_argument("--shift-ms", type=float, nargs="+", default=[0.0, -10.0])
    ap.add_argument("--depth-offset-ms", type=float, nargs="+", default=[0.0, -10.0, -20.0, -30.0])
    ap.add_argument("--depth-readout-ms", type=float, nargs="+", default=[0.0, 30.0])
    ap.add_argument("--readout-ms", type=float, default=30.0, help="colour rolling-shutter readout")
    args = ap.parse_args()
    print("stillness (median / p90 of each point's drift at its last valid frame over its depth), per chunk,"
          " of exact tracks lifted with the ground-truth poses")
    best = None
    for r in sweep(args.folder, args.window, args.shift_ms, args.depth_readout_ms, args.depth_offset_ms,
                   args.readout_ms):
        med = [100 * np.median(d) for d in r["drift"]]
        p90 = [100 * np.percentile(d, 90) for d in r["drift"]]
        cells = " | ".join(f"[{a},{b}) {m:5.2f} / {p:5.2f} %" for (a, b), m, p in zip(r["chunks"], med, p90))
        name = (f"ground truth {r['shift_ms']:+4.0f} ms, depth readout {r['depth_readout_ms']:2.0f} ms, "
                f"depth offset {r['offset_ms']:+4.0f} ms")
        print(f"{name}: {cells}")
        if best is None or max(med) < best[0]:
            best = (max(med), max(p90), name)
    print(f"lowest worst-chunk median: {best[0]:.2f} % (p90 {best[1]:.2f} %) at {best[2]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
