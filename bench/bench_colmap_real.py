"""Our COLMAP path against pycolmap's own default pipeline, on the shared real recordings as RGB only (issue 33).

    .venv/bin/python bench/bench_colmap_real.py [--inputs redkitchen_tum tum_fr1_rpy] [--query-stride 5]

Each recording is fed as ``tests/camera/test_colmap_real.py`` feeds it (an image folder of its colour
frames with a K sidecar, TUM's distortion; 7-Scenes' colour camera K and its ground truth moved into
the colour camera), then:

* **ours**: ``process_input`` with ``--pose colmap --chunking fixed`` at ``--query-stride``; every
  triplet scored by ``tests/camera/realscore.py`` (median rotation error, translation as % of the
  triplet's path with one least-squares scale);
* **pycolmap's default**: SIFT features on every frame (one camera with the same K and distortion),
  sequential matching, the incremental mapper; its largest model's poses are cut into the same
  triplet windows as ours and scored the same way. A window counts as 3D when its reference frame and
  at least 90 % of its frames are registered (our backend's own rule, ``camera.min_good_frames``).

Printed per input, method and reference: wall seconds, triplets 3D of total, median and worst
rotation error, median translation error. 7-Scenes is scored against its own ground truth and, where
the shared data has it, against the colour camera's SfM pseudo ground truth (``groundtruth_sfm.txt``,
scripts/import_7scenes_pgt.py; docs/colmap.md says why it is the better reference). Run by hand
(minutes per input); not part of CI.

Measured (this 2-core machine, quiet, query stride 5, commit after e50e1ba):

    redkitchen_tum  traceforge colmap    28.9 s  3D 24 of 27  rotation 0.29 deg (worst 2.36)  translation 6.5 %
    redkitchen_tum  pycolmap default    265.8 s  3D 27 of 27  rotation 1.68 deg (worst 8.91)  translation 37.1 %
    tum_fr1_rpy     traceforge colmap    21.9 s  3D  0 of 33  (2D, each with its reason)
    tum_fr1_rpy     pycolmap default    230.9 s  3D 32 of 33  rotation 2.03 deg (worst 8.11)  translation 41.0 %

Again after 3ec534a (a moving cluster per query grid), redkitchen only, on a machine busy with other
work (so only the ratio of the times means anything; pycolmap's incremental mapper this time made a
far better model than in the run above):

    redkitchen_tum  traceforge colmap   179.0 s  3D 26 of 27  rotation 0.32 deg (worst 2.70)  translation 6.5 %  [groundtruth.txt]
    redkitchen_tum  traceforge colmap   179.0 s  3D 26 of 27  rotation 0.17 deg (worst 0.83)  translation 2.6 %  [groundtruth_sfm.txt]
    redkitchen_tum  pycolmap default    668.6 s  3D 27 of 27  rotation 0.44 deg (worst 2.56)  translation 7.0 %  [groundtruth.txt]
    redkitchen_tum  pycolmap default    668.6 s  3D 27 of 27  rotation 0.08 deg (worst 0.33)  translation 1.1 %  [groundtruth_sfm.txt]

pycolmap registers nearly every frame and takes 3.7-9x as long. Against the SfM pseudo ground truth
(itself a COLMAP reconstruction, from thousands of images) its good run is more accurate than ours on
redkitchen; on fr1_rpy's fast turns its windows are degrees off where ours are honestly 2D.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "tests" / "camera"), str(REPO / "tests")]
from realscore import TripletScore, pose_scores, rgb_only_folder, score_triplets, table_row  # noqa: E402
from test_real_rgbd import COLOR_FROM_DEPTH, COLOR_K  # noqa: E402

from traceforge import geometry as geo  # noqa: E402
from traceforge.config import Config  # noqa: E402
from traceforge.evaluate import read_pose_file  # noqa: E402
from traceforge.pipeline import process_input  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "real"
GT = {"redkitchen_tum": "groundtruth.txt", "tum_fr1_rpy": "groundtruth_per_frame_corrected.txt"}
SFM_GT = "groundtruth_sfm.txt"


def prepare(name: str, tmp: Path) -> tuple[Path, np.ndarray | None]:
    """The RGB-only folder of a recording and the colour camera's pose in its ground truth's camera."""
    folder = rgb_only_folder(DATA / name, tmp / name)
    if name == "redkitchen_tum":
        (folder / "traceforge.json").write_text(json.dumps({"K": COLOR_K, "fps": 30}))
        return folder, COLOR_FROM_DEPTH
    return folder, None


def references(name: str, E) -> list[tuple[str, Path, np.ndarray | None]]:
    """(label, pose file, colour camera in its camera) to score against: the recording's ground truth,
    and for 7-Scenes also the colour camera's SfM pseudo ground truth where the shared data has it
    (``groundtruth_sfm.txt``, scripts/import_7scenes_pgt.py; docs/colmap.md)."""
    refs = [(GT[name], DATA / name / GT[name], E)]
    if (DATA / name / SFM_GT).is_file():
        refs.append((SFM_GT, DATA / name / SFM_GT, None))
    return refs


def ours(folder: Path, out: Path, stride: int) -> float:
    cfg = Config()
    cfg.pose, cfg.chunk.method, cfg.chunk.query_stride = "colmap", "fixed", stride
    t0 = time.perf_counter()
    m = process_input(folder, out, "v", cfg)
    if m["status"] != "done":
        raise RuntimeError(f"{folder}: {m.get('error')}")
    return time.perf_counter() - t0


def pycolmap_default(folder: Path, work: Path) -> tuple[float, dict[int, np.ndarray]]:
    """Wall seconds and cam_from_world (4, 4) per registered frame index of pycolmap's default run."""
    import pycolmap

    sc = json.loads((folder / "traceforge.json").read_text())
    K = np.asarray(sc["K"], float)
    dist = list(sc.get("dist", []))[:4]
    opts = pycolmap.ImageReaderOptions()
    if dist:  # TUM fr1: plumb_bob k1 k2 p1 p2 (k3 is 0) -> COLMAP's OPENCV model
        opts.camera_model = "OPENCV"
        opts.camera_params = ",".join(str(x) for x in [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist])
    else:
        opts.camera_model = "PINHOLE"
        opts.camera_params = ",".join(str(x) for x in [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    work.mkdir(parents=True, exist_ok=True)
    db = work / "db.db"
    images = [p.name for p in sorted(folder.iterdir()) if p.suffix.lower() in (".png", ".jpg")]
    t0 = time.perf_counter()
    pycolmap.extract_features(db, folder, image_names=images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=opts)
    pycolmap.match_sequential(db)
    mopts = pycolmap.IncrementalPipelineOptions()
    mopts.ba_refine_focal_length = mopts.ba_refine_principal_point = mopts.ba_refine_extra_params = False
    recs = pycolmap.incremental_mapping(db, folder, work / "sparse", options=mopts)
    dt = time.perf_counter() - t0
    if not recs:
        return dt, {}
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    poses = {}
    for im in rec.images.values():
        if im.has_pose:
            poses[int(Path(im.name).stem)] = np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]])
    return dt, poses


def score_windows(ref: list[TripletScore], poses: dict[int, np.ndarray], gt_file: Path, E,
                  min_good: float) -> list[TripletScore]:
    """pycolmap's poses scored over our triplets' windows, as realscore scores ours."""
    _, world_from_cam = read_pose_file(gt_file)
    E = np.eye(4) if E is None else np.asarray(E, float)
    out = []
    for r in ref:
        f, e = r.frames
        idx = np.arange(f, e)
        have = np.array([i in poses for i in idx])
        s = TripletScore(r.key, r.frames, "2d", "not registered")
        if f in poses and have.mean() >= min_good:
            est = np.full((len(idx), 4, 4), np.nan)
            for j, i in enumerate(idx):
                if i in poses:
                    est[j] = poses[i] @ geo.invert(poses[f])
            cam_from_world = geo.invert(world_from_cam[idx])
            gt = E @ cam_from_world @ geo.invert(cam_from_world[0]) @ geo.invert(E)
            s.mode, s.reason = "3d", None
            s.rot_deg, s.trans_pct = pose_scores(est, gt)
        out.append(s)
    return out


def line(name: str, method: str, wall: float, scores: list[TripletScore]) -> str:
    r = table_row(scores)
    return (f"{name:15s} {method:18s} {wall:7.1f} s  3D {r['n_3d']:2d} of {r['n']:2d}  rotation median "
            f"{r['rot_deg']:.2f} deg (worst {r['worst_rot_deg']:.2f})  translation {r['trans_pct']:.1f} % of path")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", nargs="+", default=list(GT))
    ap.add_argument("--query-stride", type=int, default=5)
    args = ap.parse_args(argv)
    min_good = Config().camera.min_good_frames
    with tempfile.TemporaryDirectory(prefix="tf-bench-colmap-real-") as d:
        tmp = Path(d)
        for name in args.inputs:
            if not (DATA / name).is_dir():
                print(f"{name}: skipped ({DATA / name} is absent)")
                continue
            folder, E = prepare(name, tmp)
            refs = references(name, E)
            wall = ours(folder, tmp / f"out-{name}", args.query_stride)
            mine = {label: score_triplets(tmp / f"out-{name}" / "v", f, None, e) for label, f, e in refs}
            for label, *_ in refs:
                print(line(name, "traceforge colmap", wall, mine[label]) + f"  [{label}]", flush=True)
            wall_b, poses = pycolmap_default(folder, tmp / f"colmap-{name}")
            for label, f, e in refs:
                base = score_windows(mine[label], poses, f, e, min_good)
                print(line(name, "pycolmap default", wall_b, base) + f"  ({len(poses)} frames registered)  [{label}]",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
