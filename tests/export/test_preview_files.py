"""Previews: overlay mp4/gif and the 3D trace picture, from a real pipeline output."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from traceforge.pipeline import process_input
from traceforge.rawfile import read_raw
from traceforge.synthetic.writers import write_tum, write_video

from scenetools import fixed_config




@pytest.fixture(scope="module")
def outputs(rgbd_scene, tmp_path_factory):
    seq = rgbd_scene
    root = tmp_path_factory.mktemp("preview")
    write_tum(root / "scene_tum", seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=seq.cam_from_world)
    write_video(root / "clip.mp4", seq.rgb, seq.fps)
    out = root / "out"
    m = process_input(root / "scene_tum", out, "scene_tum", fixed_config())
    assert m["n_chunks"] == 2 and m["n_3d"] == m["n_triplets"] == 8
    cfg2d = fixed_config(pose="none")  # the RGB-only clip stands for a 2D chunk
    m2 = process_input(root / "clip.mp4", out, "clip", cfg2d)
    assert m2["n_2d"] == m2["n_triplets"] >= m2["n_chunks"] >= 1
    return seq, out


def _load(folder, key):
    meta = json.loads((folder / f"{key}.json").read_text())
    raw = read_raw(folder, key, meta)
    return meta, raw


@pytest.mark.parametrize("video_id", ["scene_tum", "clip"])
def test_write_previews(outputs, video_id, tmp_path):
    import av
    from PIL import Image

    from traceforge.preview import write_previews

    seq, out = outputs
    key = f"{video_id}-0000-000000"  # previews belong to the chunk's first triplet
    meta, raw = _load(out / video_id, key)
    a, b = meta["frames"]
    # write beside a copy of the trace so write_previews finds trace.npy/valid.npy by stem
    for ext in ("trace.npy", "valid.npy"):
        (tmp_path / f"{key}.{ext}").write_bytes((out / video_id / f"{key}.{ext}").read_bytes())
    paths = write_previews(seq.rgb[a:b], raw, meta, tmp_path / key)
    names = sorted(p.name for p in paths)
    assert names == sorted([f"{key}.preview.mp4", f"{key}.preview.gif", f"{key}.trace3d.png"])
    with av.open(str(tmp_path / f"{key}.preview.mp4")) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264"
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == b - a and frames[0].shape == seq.rgb.shape[1:]
    # the overlay changed the frames (tracks were drawn)
    assert np.abs(frames[5].astype(int) - seq.rgb[a + 5].astype(int)).mean() > 2
    gif = Image.open(tmp_path / f"{key}.preview.gif")
    assert gif.format == "GIF" and gif.size[0] <= 320 and gif.n_frames >= 2
    png = Image.open(tmp_path / f"{key}.trace3d.png")
    assert png.format == "PNG" and png.size[0] > 100
    assert not list(tmp_path.glob(".*.tmp"))


def test_colours_and_hidden_points(outputs):
    from traceforge.preview import overlay_frames, point_colours

    seq, out = outputs
    meta, raw = _load(out / "scene_tum", "scene_tum-0000-000000")
    col = point_colours(raw, meta)
    z = raw["uvz_ref"][0, :, 2]
    near, far = np.nanargmin(z), np.nanargmax(z)
    assert col.shape == (400, 3) and not np.array_equal(col[near], col[far])  # coloured by depth
    # a point marked invisible everywhere is not drawn: blank frames stay blank except other points
    raw1 = dict(raw, vis=np.zeros_like(raw["vis"]))
    blank = np.zeros((4,) + seq.rgb.shape[1:], np.uint8)
    assert overlay_frames(blank, raw1, meta).max() == 0
    raw2 = dict(raw, vis=np.zeros_like(raw["vis"]))
    raw2["vis"][:, 210] = True
    ov = overlay_frames(blank, raw2, meta)
    ys, xs = np.nonzero(ov[3].max(-1))
    u, v = raw["uv"][3, 210]
    assert ys.size > 0 and np.all(np.abs(xs - u) < 12) and np.all(np.abs(ys - v) < 12)
    meta2d, raw2d = _load(out / "clip", "clip-0000-000000")
    c2 = point_colours(raw2d, meta2d)
    assert not np.array_equal(c2[0], c2[399])  # by index


def test_preview_files_bytes(outputs):
    from traceforge.preview import preview_files

    seq, out = outputs
    meta, raw = _load(out / "scene_tum", "scene_tum-0001-000029")
    a, b = meta["frames"]
    files = preview_files(seq.rgb[a:b], raw, meta, np.load(out / "scene_tum" / "scene_tum-0001-000029.trace.npy"),
                          np.load(out / "scene_tum" / "scene_tum-0001-000029.valid.npy"))
    assert set(files) == {"preview.mp4", "preview.gif", "trace3d.png"}
    assert files["trace3d.png"][:8] == b"\x89PNG\r\n\x1a\n" and files["preview.gif"][:3] == b"GIF"


def test_imports_stay_light():
    code = ("import sys, traceforge, traceforge.preview, traceforge.export.cli, traceforge.export.tracegen, "
            "traceforge.export.foxglove; bad = [m for m in ('av', 'mcap', 'matplotlib', 'torch', "
            "'foxglove_schemas_protobuf', 'mcap_protobuf', 'PIL') if m in sys.modules]; print(bad); "
            "sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
