"""Foxglove MCAP export, read back with the mcap library."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.pipeline import process_input
from traceforge.synthetic.writers import write_tum, write_video

from scenetools import fixed_config

pytest.importorskip("foxglove_schemas_protobuf")
pytest.importorskip("mcap_protobuf")




@pytest.fixture(scope="module")
def out(rgbd_scene, tmp_path_factory):
    seq = rgbd_scene
    root = tmp_path_factory.mktemp("fox")
    write_tum(root / "scene_tum", seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=seq.cam_from_world)
    write_video(root / "clip.mp4", seq.rgb[:24], seq.fps)
    o = root / "out"
    process_input(root / "scene_tum", o, "scene_tum", fixed_config())
    cfg2d = fixed_config(pose="none")  # the RGB-only clip stands for a 2D chunk
    process_input(root / "clip.mp4", o, "clip", cfg2d)
    return o


def _read(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = r.get_summary()
        msgs = [(ch.topic, sc.name, m.log_time, dec) for sc, ch, m, dec in r.iter_decoded_messages(log_time_order=True)]
    return summary, msgs


def test_foxglove_3d(out, tmp_path):
    from traceforge.export.cli import main
    from traceforge.export.foxglove import step_times_ns

    folder = out / "scene_tum"
    dest = tmp_path / "scene.mcap"
    assert main(["export", "foxglove", str(folder), "-o", str(dest)]) == 0
    summary, msgs = _read(dest)
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    assert schemas == {"foxglove.FrameTransform": "protobuf", "foxglove.CompressedImage": "protobuf",
                       "foxglove.CameraCalibration": "protobuf", "foxglove.PointCloud": "protobuf",
                       "foxglove.SceneUpdate": "protobuf"}
    topics = {}
    for topic, schema, _, _ in msgs:
        topics.setdefault(topic, set()).add(schema)
    assert topics == {"/tf": {"foxglove.FrameTransform"}, "/camera/image": {"foxglove.CompressedImage"},
                      "/camera/calibration": {"foxglove.CameraCalibration"},
                      "/depth/points": {"foxglove.PointCloud"}, "/traces": {"foxglove.SceneUpdate"}}
    count = {t: sum(1 for m in msgs if m[0] == t) for t in topics}
    # 2 chunks: one image/tf/calibration/cloud each; 32 updates per chunk + 1 deletion between them
    assert count == {"/tf": 2, "/camera/image": 2, "/camera/calibration": 2, "/depth/points": 2, "/traces": 65}
    times = [m[2] for m in msgs]
    assert times == sorted(times)

    key = "scene_tum-0000-000000"  # the chunk's first triplet is what the export shows
    meta = json.loads((folder / f"{key}.json").read_text())
    K = np.array(meta["K"])
    img = next(m[3] for m in msgs if m[0] == "/camera/image")
    assert img.format == "jpeg" and img.data == (folder / f"{key}.rgb.jpg").read_bytes()
    assert img.frame_id == "ref_camera"

    # point cloud: x, y, z float32 + colour in the reference camera
    pc = next(m[3] for m in msgs if m[0] == "/depth/points")
    assert [f.name for f in pc.fields] == ["x", "y", "z", "red", "green", "blue", "alpha"]
    assert pc.frame_id == "ref_camera" and pc.point_stride == 16
    rec = np.frombuffer(pc.data, dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
    depth = cv2.imread(str(folder / f"{key}.depth.png"), cv2.IMREAD_UNCHANGED)
    assert len(rec) == int((depth[::2, ::2] > 0).sum())
    uv = geo.project(rec["xyz"].astype(np.float64), K)[:, :2]
    assert np.allclose(uv, np.round(uv), atol=1e-2)  # back-projected pixel centres
    u, v = np.round(uv).astype(int).T
    assert np.allclose(rec["xyz"][:, 2], depth[v, u] / 1000.0, atol=1e-6)

    tf = next(m[3] for m in msgs if m[0] == "/tf")
    R = geo.quat_to_matrix(np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w]))
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0]) and np.allclose(R @ [0, 1, 0], [0, 0, -1])

    # traces grow over time; one fully valid point's strip matches the stored trace
    trace = np.load(folder / f"{key}.trace.npy")
    valid = np.load(folder / f"{key}.valid.npy")
    k = int(np.flatnonzero(valid.all(1))[0])
    xyz = geo.lift(trace[k, :, :2].astype(np.float64), trace[k, :, 2].astype(np.float64), K)
    ups = [m for m in msgs if m[0] == "/traces"][:32]
    assert [m[2] for m in ups] == step_times_ns(meta, 32)
    assert ups[0][2] == 0 and ups[-1][2] == pytest.approx((meta["frames"][1] - 1) / meta["fps"] * 1e9, abs=1e3)
    for i in (1, 10, 31):
        ent = ups[i][3].entities[0]
        assert ent.id == key and ent.frame_id == "ref_camera"
        assert all(line.type == 0 for line in ent.lines)  # LINE_STRIP
        pts = [np.array([[p.x, p.y, p.z] for p in line.points]) for line in ent.lines]
        assert any(p.shape == (i + 1, 3) and np.allclose(p, xyz[: i + 1], atol=1e-5) for p in pts)
        assert all(len(line.colors) == len(line.points) for line in ent.lines)
    assert len(ups[31][3].entities[0].lines) >= int(valid.all(1).sum())
    dele = [m[3] for m in msgs if m[0] == "/traces" and len(m[3].deletions)]
    assert len(dele) == 1 and dele[0].deletions[0].id == key


def test_foxglove_2d_and_errors(out, tmp_path):
    from traceforge.export.cli import main

    dest = tmp_path / "clip.mcap"
    assert main(["export", "foxglove", str(out / "clip"), "-o", str(dest)]) == 0
    summary, msgs = _read(dest)
    topics = {m[0] for m in msgs}
    assert "/camera/image" in topics and "/traces" not in topics and "/depth/points" not in topics
    assert main(["export", "foxglove", str(tmp_path), "-o", str(tmp_path / "x.mcap")]) == 2
