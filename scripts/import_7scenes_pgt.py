"""Put a 7-Scenes sequence's SfM pseudo ground truth beside its TUM-layout copy, as ``groundtruth_sfm.txt``.

7-Scenes' own ground truth is the depth camera's path from KinectFusion. Brachmann et al. ("On the
Limits of Pseudo Ground Truth in Visual Camera Re-localisation", ICCV 2021) re-estimated every
colour image's pose with COLMAP over all images of a scene. On redkitchen frames 0-149 the two
disagree by a rotation that grows to about 3.5 degrees over the 150 frames (0.4 by frame 36), and
the recording's own depth sides with the SfM poses over frames 96-143 (docs/rgbd.md). The RGB-only
test (tests/camera/test_colmap_real.py) scores against this file when it is there.

    .venv/bin/python scripts/import_7scenes_pgt.py PGT_FILE SEQ FOLDER [--first N]

* ``PGT_FILE``: ``pgt/sfm/7scenes/<scene>_train.txt`` (or ``_test.txt``) of
  github.com/tsattler/visloc_pseudo_gt_limitations: lines ``seq-XX/frame-NNNNNN.color.png qw qx qy
  qz tx ty tz f``, world to colour camera (COLMAP's convention); same licence as 7-Scenes.
* ``SEQ``: the sequence, e.g. ``seq-01``; row i of FOLDER's ``rgb.txt`` is its frame ``first + i``.
* Writes ``FOLDER/groundtruth_sfm.txt`` (``--out`` elsewhere): ``timestamp tx ty tz qx qy qz qw``,
  colour camera to world, at ``rgb.txt``'s timestamps, in ``groundtruth.txt``'s layout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from traceforge import geometry as geo
from traceforge.io.tum import pose_lines, read_tum_list


def read_pgt(path: Path, seq: str) -> tuple[dict[int, np.ndarray], float]:
    """{frame index: world_from_cam (4, 4)} of one sequence, and the median focal (px)."""
    poses, focals = {}, []
    for ln in path.read_text().splitlines():
        parts = ln.split()
        if len(parts) < 8 or not parts[0].startswith(seq + "/"):
            continue
        frame = int(parts[0].split("frame-")[1].split(".")[0])
        qw, qx, qy, qz, tx, ty, tz = map(float, parts[1:8])
        cam_from_world = geo.se3(geo.quat_to_matrix(np.array([qx, qy, qz, qw])), np.array([tx, ty, tz]))
        poses[frame] = geo.invert(cam_from_world)
        if len(parts) > 8:
            focals.append(float(parts[8]))
    return poses, float(np.median(focals)) if focals else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pgt_file", type=Path)
    ap.add_argument("seq", help="the sequence, e.g. seq-01")
    ap.add_argument("folder", type=Path, help="the TUM-layout folder (rgb.txt)")
    ap.add_argument("--first", type=int, default=0, help="the sequence's frame that rgb.txt's first row is")
    ap.add_argument("--out", type=Path, help="default: FOLDER/groundtruth_sfm.txt")
    a = ap.parse_args(argv)
    stamps, _ = read_tum_list(a.folder / "rgb.txt")
    poses, focal = read_pgt(a.pgt_file, a.seq)
    frames = [a.first + i for i in range(len(stamps))]
    missing = [f for f in frames if f not in poses]
    if missing:
        print(f"{a.pgt_file}: no pose for {a.seq} frame(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}",
              file=sys.stderr)
        return 2
    out = a.out or a.folder / "groundtruth_sfm.txt"
    head = (f"# SfM pseudo ground truth of 7-Scenes {a.seq} frames {frames[0]}-{frames[-1]} (Brachmann et al., "
            f"ICCV 2021; {a.pgt_file.name}), colour camera, focal {focal:g} px\n"
            "# timestamp tx ty tz qx qy qz qw (camera-to-world)\n")
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(head + pose_lines([f"{t:.6f}" for t in stamps], np.stack([poses[f] for f in frames])))
    tmp.replace(out)
    print(f"wrote {out}: {len(frames)} poses")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
