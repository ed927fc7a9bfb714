"""``traceforge report`` on the hand-built output whose numbers are known (tests/exporttools.py)."""

from __future__ import annotations

import json
import re

import pytest

from traceforge.export.cli import main as export_main
from traceforge.export.report import collect, gallery_sample, reason_kind

from exporttools import write_known_out

pytest.importorskip("matplotlib", reason="the report extra (matplotlib) is not installed")


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "out"
    return out, write_known_out(out)


def test_numbers(known):
    out, keys = known
    d = collect(out)
    assert d["videos"] == {"total": 2, "done": 2, "failed": 0}
    assert (d["chunks"], d["triplets"]) == (3, 6)
    assert d["split"]["3d"] == 4 and d["split"]["2d"] == 2 and d["split"]["frac_3d"] == pytest.approx(4 / 6, abs=1e-4)
    assert d["reasons_2d"] == {"static camera": 2}
    kept = {f["filter"]: f["kept"] for f in d["filters"]}
    # the same survivors as tests/export/test_export_filters.py
    assert kept == {"--mode 3d": 4, "--min-visible 0.8": 5, "--min-conf 0.5": 5,
                    "--mode 3d --min-arc-length 0.05": 3, "--mode 2d --min-arc-length 20": 1}
    dist = d["distributions"]
    assert dist["visible_frac"]["n"] == 6 and sum(dist["visible_frac"]["counts"]) == 6
    assert dist["arc_length_3d_m"]["n"] == 4 and dist["arc_length_2d_px"]["n"] == 2
    assert dist["depth_fill"]["n"] == 4  # measured for the 3D triplets only
    assert dist["chunk_length_frames"]["mean"] == 40
    assert dist["conf"]["median"] == pytest.approx(0.9, abs=1e-6)
    src = {r["video_id"]: r for r in d["per_source"]}
    assert (src["vid_a"]["n_3d"], src["vid_b"]["n_2d"]) == (4, 2)
    assert src["vid_a"]["visible_frac"] == pytest.approx((1 + 0.5 + 1 + 1) / 4, abs=1e-4)
    # every video's triplets spread evenly, the videos taken in turn
    assert [g["key"] for g in d["gallery"]] == [keys[0], keys[4], keys[1], keys[5], keys[2], keys[3]]


def test_gallery_sample_spreads_over_videos():
    from types import SimpleNamespace
    from pathlib import Path

    ts = [SimpleNamespace(folder=Path(v), i=i) for v, n in (("a", 30), ("b", 2), ("c", 10)) for i in range(n)]
    got = [(t.folder.name, t.i) for t in gallery_sample(ts, 12)]
    assert len(got) == 12 and got[:3] == [("a", 0), ("b", 0), ("c", 0)]
    # b can use 2 of its 4 slots; the other 2 go to a and c (5 each), spread over each video
    assert [i for v, i in got if v == "b"] == [0, 1]
    assert [i for v, i in got if v == "a"] == [0, 7, 14, 22, 29]
    assert [i for v, i in got if v == "c"] == [0, 2, 4, 7, 9]


def test_reason_kinds_count_together():
    a = "only 12% of grid points have depth in the reference frame (needs 30%)"
    b = "only 7% of grid points have depth in the reference frame (needs 30%)"
    assert reason_kind(a) == reason_kind(b) == "only #% of grid points have depth in the reference frame (needs #%)"


def test_cli_writes_page_and_json(known, tmp_path, capsys):
    out, keys = known
    page = tmp_path / "r" / "report.html"
    assert export_main(["report", str(out), "-o", str(page), "--mode", "3d", "--min-conf", "0.5"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["html"] == str(page) and res["triplets"] == 6
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    kept = {f["filter"]: f["kept"] for f in data["filters"]}
    assert kept["--mode 3d --min-conf 0.5"] == 3 and kept["--mode 3d"] == 4
    assert all(not k.startswith("_") for g in data["gallery"] for k in g)  # no local paths in the JSON
    html = page.read_text()
    imgs = re.findall(r'<img [^>]*src="([^"]+)"', html)
    assert len(imgs) == 8 + 6 and all(s.startswith("data:image/") for s in imgs)  # self-contained
    for href in re.findall(r'<a href="([^"]+)"', html):  # the gallery's links reach the files
        assert (page.parent / href).resolve().is_file(), href
    assert "http://" not in html and "https://" not in html
    assert export_main(["report", str(tmp_path / "none")]) == 2
    assert "is not a folder" in capsys.readouterr().err
