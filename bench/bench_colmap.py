"""RGB-only 3D: pycolmap's default SfM pipeline (baseline) against TraceForge's colmap backend.

    .venv/bin/python bench/bench_colmap.py [VIDEO] [--frames 240]

Without VIDEO an 8 s 640x480 30 fps orbit clip is rendered (cached in /tmp/traceforge_bench_colmap).
(a) baseline: 80 of the frames as images, pycolmap.extract_features (SIFT), match_sequential,
incremental_mapping; (b) ours: traceforge.pipeline.process_input with pose = "colmap", one chunk.
Prints both times, their ratio, the real-time factor and the camera-centre errors after a similarity
alignment (% of the path length), against the renderer's ground truth.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from traceforge import geometry as geo

CACHE = Path("/tmp/traceforge_bench_colmap")


def scene(n: int):
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    CACHE.mkdir(exist_ok=True)
    f = CACHE / f"orbit_{n}.npz"
    if not f.exists():
        seq = render(SceneSpec(width=640, height=480, n_frames=n, camera="orbit", object_motion=[(40, 120)], seed=1))
        np.savez(f, rgb=seq.rgb, K=seq.K, cam=seq.cam_from_world, fps=seq.fps)
        write_video(CACHE / f"orbit_{n}.mp4", seq.rgb, seq.fps)
    d = np.load(f)
    return d["rgb"], d["K"], d["cam"], float(d["fps"]), CACHE / f"orbit_{n}.mp4"


def centre_error(est_cam_from_x: np.ndarray, gt_cam_from_x: np.ndarray) -> float:
    ce, cg = geo.camera_centres(est_cam_from_x), geo.camera_centres(gt_cam_from_x)
    ok = np.all(np.isfinite(ce), axis=1)
    s, R, t = geo.umeyama(ce[ok], cg[ok])
    path = np.linalg.norm(np.diff(cg, axis=0), axis=1).sum()
    return float(np.linalg.norm(s * ce[ok] @ R.T + t - cg[ok], axis=1).mean() / path * 100)


def baseline(rgb, gt, work: Path, n_img: int = 80):
    import cv2
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    idx = np.linspace(0, len(rgb) - 1, n_img).round().astype(int)
    img_dir = work / "images"
    img_dir.mkdir(exist_ok=True)
    for i in idx:
        cv2.imwrite(str(img_dir / f"{i:05d}.jpg"), cv2.cvtColor(rgb[i], cv2.COLOR_RGB2BGR))
    db = work / "db.db"
    db.unlink(missing_ok=True)
    t0 = time.perf_counter()
    pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE)
    pycolmap.match_sequential(db)
    recs = pycolmap.incremental_mapping(db, img_dir, work / "sparse")
    dt = time.perf_counter() - t0
    if not recs:
        return dt, None, 0
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    est, g = [], []
    for im in rec.images.values():
        if im.has_pose:
            i = int(Path(im.name).stem)
            est.append(np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]))
            g.append(gt[i])
    return dt, centre_error(np.array(est), np.array(g)), rec.num_reg_images()


def ours(video: Path, gt, out: Path):
    from traceforge.config import Config
    from traceforge.pipeline import process_input
    from traceforge.rawfile import read_raw

    cfg = Config()
    cfg.pose = "colmap"
    cfg.chunk.method = "fixed"
    cfg.chunk.window = 100000
    t0 = time.perf_counter()
    m = process_input(video, out, "bench", cfg)
    dt = time.perf_counter() - t0
    key = m["chunks"][0]["triplets"][0]  # the chunk-start triplet: poses over the whole clip
    meta = json.loads((out / "bench" / f"{key}.json").read_text())
    raw = read_raw(out / "bench", key, meta)  # contract v3: the chunk's rows, v2: the triplet's raw.npz
    err = centre_error(raw["cam_from_ref"], gt[: len(raw["cam_from_ref"])]) if meta["mode"] == "3d" else None
    return dt, err, meta, m


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?", type=Path)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--skip-baseline", action="store_true")
    args = ap.parse_args()
    rgb, K, gt, fps, video = scene(args.frames)
    if args.video:
        video = args.video
    dur = len(rgb) / fps
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.skip_baseline:
            tb, eb, nb = baseline(rgb, gt, tmp / "baseline")
            print(f"baseline pycolmap SIFT+sequential+incremental (80 imgs): {tb:7.2f} s, "
                  f"{nb} registered, centre error {eb if eb is None else round(eb, 3)} % of path")
        to, eo, meta, m = ours(video, gt, tmp / "ours")
        print(f"ours (traceforge process, pose=colmap, {len(rgb)} frames): {to:7.2f} s, mode {meta['mode']}, "
              f"centre error {eo if eo is None else round(eo, 3)} % of path; reason {meta['reason']}")
        print("  stages:", m["timings_s"])
        print("  quality:", {k: v for k, v in meta["quality"].items() if not isinstance(v, list)})
        print(f"real-time factor (clip {dur:.1f} s / ours): {dur / to:.2f}x")
        if not args.skip_baseline:
            print(f"speed-up baseline / ours: {tb / to:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
