"""scripts/stillness_floor.py: exact tracks lifted with exact poses stand still on a synthetic
recording, a planted depth-stamp offset shows up and the offset that undoes it is found; on TUM
fr1_rpy it measures what the recording itself allows (issue 14's stillness bound)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from traceforge.synthetic.writers import write_tum

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "stillness_floor.py"
FR1 = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "tum_fr1_rpy"


def load_script():
    spec = importlib.util.spec_from_file_location("stillness_floor", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def worst_median(row: dict) -> float:
    return max(float(np.median(d)) for d in row["drift"])


def test_exact_poses_and_depth_stand_still_and_a_planted_depth_delay_is_found(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=24, camera="orbit", object_motion=[], seed=5)
    rec = write_tum(tmp_path / "rec", seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=seq.cam_from_world)
    mod = load_script()
    # A global-shutter camera with simultaneous depth: the floor is the depth sampling's alone.
    exact = mod.sweep(rec, window=12, depth_readouts_ms=(0.0,), readout_ms=0.0)[0]
    assert len(exact["chunks"]) == 2 and all(len(d) > 200 for d in exact["drift"])
    assert worst_median(exact) < 0.0005, exact  # measured 0.003 %
    # The depth stamps say 15 ms later than the images were taken (less than half a frame, so the
    # reader pairs the same images): depth is read where the camera was not yet, and the traces
    # drift; telling the script the offset undoes it.
    lines = (rec / "depth.txt").read_text().splitlines(keepends=True)
    (rec / "depth.txt").write_text("".join(
        line if line.startswith("#") else f"{float(line.split()[0]) + 0.015:.6f} {line.split()[1]}\n"
        for line in lines))
    rows = {r["offset_ms"]: worst_median(r) for r in mod.sweep(
        rec, window=12, depth_readouts_ms=(0.0,), readout_ms=0.0, offsets_ms=(0.0, -10.0, -15.0, -20.0))}
    # Measured 0.11 % / 0.036 % / 0.003 % / 0.036 %: the sweep's lowest is the planted offset.
    assert rows[0.0] > 10 * rows[-15.0] and min(rows, key=rows.get) == -15.0, rows
    assert rows[-15.0] < 0.0005, rows


@pytest.mark.real
def test_fr1_rpy_ground_truth_poses_drift_beyond_the_stillness_bound():
    """Issue 14 asks for a stillness median of at most 1 % and a 90th percentile of at most 4 % per
    chunk on fr1_rpy. With the motion capture's own poses and exact tracks, at the timing the
    pipeline uses (colour and depth readout 30 ms, depth at its stamp), the chunks drift 2.1 / 5.2 /
    2.2 / 2.5 % (median; p90 3.7 / 10.0 / 8.5 / 10.8 %). Over 72 timing settings (ground truth
    re-timed -20..+10 ms, depth readout 0 / 15 / 30 ms, depth stamps -40..+10 ms) the lowest
    worst-chunk median is 1.74 % and the lowest worst-chunk p90 5.5 %; chunk [48, 96) never goes
    below 1.30 % / 5.3 %. The pipeline's own figures (2.1 / 2.9 / 2.7 / 1.8 %) are at this level:
    the recording's depth and its motion capture disagree by more than the bound (docs/rgbd.md)."""
    if not FR1.is_dir():
        pytest.skip(f"real data not available: {FR1} is absent (it lives beside the checkout)")
    row = load_script().sweep(FR1)[0]
    med = [float(np.median(d)) for d in row["drift"]]
    assert len(med) == 4 and med[1] > 0.04 and min(med) > 0.015, med
