"""Event chunking through `process_input`: two passes over a video, chunks and their three frames,
and a clear failure when nothing moves."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from traceforge.batch import run_one
from traceforge.config import Config, ConfigError
from traceforge.io.errors import InputError
from traceforge.pipeline import process_input
from traceforge.synthetic.writers import write_video

from test_events_synthetic import MOTIONS, N_FRAMES, check_against_truth


@pytest.fixture(autouse=True)
def no_model(monkeypatch):
    monkeypatch.delenv("TRACEFORGE_VLM_BASE_URL", raising=False)
    monkeypatch.delenv("TRACEFORGE_VLM_MODEL", raising=False)


def test_video_is_cut_at_motion_events_with_three_frames_per_chunk(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=N_FRAMES, camera="orbit", object_motion=MOTIONS, seed=2)
    write_video(tmp_path / "clip.mp4", seq.rgb, seq.fps)
    out = tmp_path / "out"
    m = process_input(tmp_path / "clip.mp4", out, "clip", Config())  # events is the default
    assert m["status"] == "done" and m["chunking"]["method"] == "events"
    assert m["chunking"]["n_frames"] == N_FRAMES and len(m["chunking"]["events"]) == 3
    spans = [tuple(c["frames"]) for c in m["chunks"]]
    check_against_truth(spans, MOTIONS)  # through H.264 too
    assert "events" in m["timings_s"]
    folder = out / "clip"
    for c in m["chunks"]:
        key = c["triplets"][0]  # the chunk's extras are fields of its first triplet
        for other in c["triplets"]:  # every triplet of the chunk shares its keyframes (and instructions)
            om = json.loads((folder / f"{other}.json").read_text())
            assert om["chunk_frames"] == c["frames"] and om["keyframes"]["start"] == c["frames"][0]
        meta = json.loads((folder / f"{key}.json").read_text())
        s, e = meta["frames"]
        assert meta["chunk_origin"] == "events"
        assert meta["keyframes"] == {"start": s, "mid": s + (e - s) // 2, "end": e - 1}
        for name in ("start", "mid", "end"):
            img = cv2.imread(str(folder / f"{key}.{name}.jpg"))
            assert img is not None and img.shape == (240, 320, 3)
            # the frame written is the source frame it names (the camera moves: every frame differs)
            idx = meta["keyframes"][name]
            rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(float)
            err = [np.abs(rgb - seq.rgb[t]).mean() for t in range(max(0, idx - 3), min(N_FRAMES, idx + 4))]
            assert int(np.argmin(err)) == idx - max(0, idx - 3) and min(err) < 8.0, err
        # the start frame is the reference frame
        ref = cv2.imread(str(folder / f"{key}.rgb.jpg")).astype(float)
        assert np.abs(ref - cv2.imread(str(folder / f"{key}.start.jpg")).astype(float)).mean() < 2.0
        # no model configured: only human instructions (none here), and it says so
        assert meta["instructions"] == [] and meta["instructions_model"] is None
        assert "no instruction model configured" in meta["instructions_note"]


def test_camera_motion_alone_makes_no_chunks_and_says_why(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=60, camera="orbit", object_motion=[], seed=2)
    write_video(tmp_path / "still.mp4", seq.rgb, seq.fps)
    out = tmp_path / "out"
    m = process_input(tmp_path / "still.mp4", out, "still", Config())
    msg = m["reason"]
    assert m["status"] == "done" and m["n_chunks"] == 0 and m["chunks"] == []
    assert "no motion events found in 60 frames" in msg and "camera motion alone" in msg
    assert "--chunking fixed" in msg and 'chunk.method="fixed"' in msg and "sidecar" in msg
    assert not list((out / "still").glob("*.trace.npy"))
    r = run_one(tmp_path / "still.mp4", out, "still", Config())
    assert r.status == "done" and r.n_chunks == 0 and "no motion events found" in r.reason
    # the same video with fixed windows is processed, as the reason says
    from traceforge.cli import main

    assert main(["process", str(tmp_path / "still.mp4"), "--out", str(tmp_path / "fixed"), "--chunking", "fixed"]) == 0
    m = json.loads((tmp_path / "fixed" / "still" / "manifest.json").read_text())
    assert m["n_chunks"] >= 1 and m["config"]["chunk"]["method"] == "fixed"


def test_a_single_frame_is_still_too_short(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=60, camera="orbit", object_motion=[], seed=2)
    write_video(tmp_path / "one.mp4", seq.rgb[:1], seq.fps)
    with pytest.raises(InputError, match="too short to make a chunk"):
        process_input(tmp_path / "one.mp4", tmp_path / "out", "one", Config())


def test_sidecar_segments_win_over_events(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=60, camera="orbit", object_motion=[], seed=2)
    write_video(tmp_path / "seg.mp4", seq.rgb, seq.fps)
    (tmp_path / "seg.json").write_text(json.dumps({"segments": [{"frames": [5, 35], "instruction": "look around"}]}))
    m = process_input(tmp_path / "seg.mp4", tmp_path / "out", "seg", Config())
    assert m["chunking"] == {"method": "sidecar"} and [c["frames"] for c in m["chunks"]] == [[5, 35]]
    meta = json.loads((tmp_path / "out" / "seg" / "seg-0000-000005.json").read_text())
    assert meta["instructions"] == [{"style": "human", "text": "look around"}]


def test_unknown_chunker_is_a_config_error(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=60, camera="orbit", object_motion=[], seed=2)
    write_video(tmp_path / "v.mp4", seq.rgb[:10], seq.fps)
    cfg = Config()
    cfg.chunk.method = "scenes"
    with pytest.raises(ConfigError, match="unknown chunker 'scenes'"):
        process_input(tmp_path / "v.mp4", tmp_path / "out", "v", cfg)
