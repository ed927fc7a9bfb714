"""bench/bench_pipeline.py on the demo's short video: its figures are the run's own (frames, video
seconds, stages, chunks of the two box motions, a child's peak RSS), printed and saved as JSON."""

from __future__ import annotations

import json
import runpy
import shutil
from pathlib import Path

from traceforge.demo import make_demo

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "bench_pipeline.py"


def test_bench_reports_the_runs_own_figures(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("TRACEFORGE_VLM_BASE_URL", raising=False)
    monkeypatch.delenv("TRACEFORGE_VLM_MODEL", raising=False)
    demo = make_demo(tmp_path / "demo")  # 60 frames at 30 fps, 320x240, the box moves at [8, 26) and [34, 52)
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(demo[1], clips / "tabletop.mp4")  # without its sidecar: the default events chunking runs
    bench_main = runpy.run_path(str(SCRIPT))["main"]  # its globals, without running it as __main__
    out = tmp_path / "figures.json"
    assert bench_main(["--data", str(clips), "--clips", "tabletop.mp4", "absent.mp4", "--json", str(out),
                       "--set", "chunk.query_stride=0"]) == 0
    printed = capsys.readouterr().out
    assert "absent.mp4: skipped" in printed and "tabletop.mp4 (320x240, 60 frames at 30 fps, 2.0 s of video)" in printed
    saved = json.loads(out.read_text())
    assert saved["sets"] == ["chunk.query_stride=0"]
    (r,) = saved["clips"]
    assert r["frames"] == 60 and r["video_s"] == 2.0 and r["size"] == [320, 240]
    assert 0 < r["decode_s"] < r["wall_s"]  # the child decodes twice, tracks and writes
    assert abs(r["realtime_x"] - 2.0 / r["wall_s"]) < 0.01 and abs(r["decode_ratio"] * r["decode_s"] / r["wall_s"] - 1) < 0.01
    st = r["stages_s"]
    assert st["events"] > 0 and st["decode"] > 0 and st["track"] > 0 and sum(st.values()) < r["wall_s"]
    assert r["events_realtime_x"] == round(2.0 / st["events"], 2)
    # the two box motions are the two chunks; query stride 0 (passed through): one triplet each
    assert r["chunking"] == "events" and r["n_chunks"] == 2 and r["n_triplets"] == 2
    assert all(s <= a and e >= b - 2 for (s, e), (a, b) in zip(r["chunks"], [(8, 26), (34, 52)]))
    assert 50 < r["peak_rss_mb"] < 2000  # a Python process with numpy and OpenCV, a tiny clip
