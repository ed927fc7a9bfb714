"""Rerun export of a hand-built output, read back with rerun's own recording reader (``rr.chunk.RrdReader``)."""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from traceforge.export.cli import main as export_main
from traceforge.rawfile import read_raw

from exporttools import K, SPEC, T, write_known_out

rr = pytest.importorskip("rerun", reason="the rerun extra (rerun-sdk) is not installed")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("rr")
    keys = write_known_out(root / "out")
    rrd = root / "a.rrd"
    assert export_main(["export", "rerun", str(root / "out" / "vid_a"), "-o", str(rrd)]) == 0
    rows: dict[str, list[dict]] = defaultdict(list)  # entity -> every row of every chunk, in time order
    static: dict[str, dict] = {}
    for c in rr.chunk.RrdReader(rrd).stream().to_chunks():
        rb = c.to_record_batch()
        if "time" in rb.schema.names:  # duration[ns] -> int nanoseconds (no Python timedelta rounding)
            i = rb.schema.get_field_index("time")
            rb = rb.set_column(i, "time", rb.column(i).cast("int64"))
        for row in rb.to_pylist():
            if c.is_static:
                static[c.entity_path] = row
            else:
                rows[c.entity_path].append(row)
    for v in rows.values():
        v.sort(key=lambda r: (r.get("step") is None, r.get("step"), r["time"]))
    return root / "out" / "vid_a", keys[:4], dict(rows), static


def test_entities_and_counts(recording):
    folder, keys, rows, static = recording
    want = set()
    for key, (_, k, *_rest) in zip(keys, SPEC):
        p = f"/chunk_{k:04d}/{key}"
        want |= {f"{p}/camera/image", f"{p}/camera/depth", f"{p}/camera/image/tracks", f"{p}/trace", f"{p}/trace/head"}
        assert static[f"{p}/camera"]["Pinhole:resolution"] == [[160.0, 120.0]]
        np.testing.assert_allclose(np.reshape(static[f"{p}/camera"]["Pinhole:image_from_camera"], (3, 3)).T, K)
        assert len(rows[f"{p}/camera/image"]) == 1 and len(rows[f"{p}/camera/depth"]) == 1
        assert len(rows[f"{p}/camera/image/tracks"]) == T  # one per source frame
        assert [r["step"] for r in rows[f"{p}/trace"]] == list(range(32))
        assert [r["step"] for r in rows[f"{p}/trace/head"]] == list(range(32))
    assert set(rows) == want
    assert "/" in static


def test_timestamps(recording):
    folder, keys, rows, _ = recording
    for key in keys:
        meta = json.loads((folder / f"{key}.json").read_text())
        p, f, fps = f"/chunk_{meta['chunk']:04d}/{key}", meta["ref_frame"], meta["fps"]
        img = rows[f"{p}/camera/image"][0]
        assert img["frame"] == f and img["time"] == round(f / fps * 1e9)
        tracks = rows[f"{p}/camera/image/tracks"]
        assert [r["frame"] for r in tracks] == list(range(f, f + T))
        assert [r["time"] for r in tracks] == [round(n / fps * 1e9) for n in range(f, f + T)]
        # step i at the source time it was sampled at: (f + retime.t[i]) / fps
        want = [round((f + t) / fps * 1e9) for t in meta["retime"]["t"]]
        assert [r["time"] for r in rows[f"{p}/trace"]] == pytest.approx(want, abs=1)


def test_one_trace_coordinates(recording):
    folder, keys, rows, _ = recording
    key = keys[0]
    p = f"/chunk_0000/{key}"
    tr = np.load(folder / f"{key}.trace.npy").astype(np.float64)
    # independent lift: X = (u - cx) Z / fx, Y = (v - cy) Z / fy
    xyz = np.stack([(tr[..., 0] - K[0, 2]) * tr[..., 2] / K[0, 0], (tr[..., 1] - K[1, 2]) * tr[..., 2] / K[1, 1],
                    tr[..., 2]], -1)
    for i in (0, 17, 31):
        head = np.asarray(rows[f"{p}/trace/head"][i]["Points3D:positions"])
        np.testing.assert_allclose(head, xyz[:, i], atol=1e-5)
    last = rows[f"{p}/trace"][31]["LineStrips3D:strips"]
    assert len(last) == 400  # every point valid over the 32 steps: one strip each
    np.testing.assert_allclose(np.asarray(last[0]), xyz[0], atol=1e-5)
    np.testing.assert_allclose(np.asarray(last[5]), xyz[5], atol=1e-5)
    tracks = rows[f"{p}/camera/image/tracks"]
    raw = read_raw(folder, key, json.loads((folder / f"{key}.json").read_text()))
    np.testing.assert_allclose(np.asarray(tracks[3]["Points2D:positions"]), raw["uv"][3][raw["vis"][3]], atol=1e-4)


def test_filters_and_errors(tmp_path, capsys):
    write_known_out(tmp_path / "out")
    rrd = tmp_path / "b.rrd"
    assert export_main(["export", "rerun", str(tmp_path / "out" / "vid_a"), "-o", str(rrd), "--min-conf", "0.5",
                        "--min-visible", "0.8"]) == 0
    assert json.loads(capsys.readouterr().out)["triplets"] == 2  # SPEC rows 0 and 3
    assert export_main(["export", "rerun", str(tmp_path / "out" / "vid_a"), "-o", str(rrd), "--mode", "2d"]) == 2
    assert "the filters kept none" in capsys.readouterr().err
    assert export_main(["export", "rerun", str(tmp_path), "-o", str(rrd)]) == 2
    assert "no manifest.json" in capsys.readouterr().err
