"""Quality filters on an output whose triplets' measures are known (tests/exporttools.py)."""

from __future__ import annotations

import json

import pytest

from traceforge.export.cli import main as export_main
from traceforge.export.filters import Filters, iter_triplets

from exporttools import SPEC, write_known_out


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    out = tmp_path_factory.mktemp("filters") / "out"
    return out, write_known_out(out)


def survivors(out, **kw) -> list[str]:
    """Keys of the triplets ``Filters(**kw)`` keeps, in manifest order."""
    return [t.key for t in iter_triplets(out, Filters(**kw))]


def test_measures_match_the_construction(known):
    out, keys = known
    got = {t.key: t.stats for t in iter_triplets(out)}
    assert list(got) == keys
    for key, (_, _, mode, vf, conf, move) in zip(keys, SPEC):
        s = got[key]
        assert s["visible_frac"] == pytest.approx(vf, abs=1e-9)
        assert s["conf"] == pytest.approx(conf, abs=1e-6)
        # 3D: metres of the movers' straight path at Z = 2 m; 2D: pixels
        assert s["arc_length"] == pytest.approx(move, rel=1e-4, abs=1e-6)
        assert s["depth_fill"] == (1.0 if mode == "3d" else None)


@pytest.mark.parametrize("kw, expect", [
    ({}, [0, 1, 2, 3, 4, 5]),
    ({"mode": "3d"}, [0, 1, 2, 3]),
    ({"mode": "2d"}, [4, 5]),
    ({"min_visible": 0.8}, [0, 2, 3, 4, 5]),
    ({"min_conf": 0.85}, [0, 1, 3, 4]),
    ({"mode": "3d", "min_arc_length": 0.1}, [0, 1, 2]),
    ({"mode": "2d", "min_arc_length": 10}, [4]),
    ({"mode": "3d", "min_visible": 0.8, "min_conf": 0.5, "min_arc_length": 0.05}, [0]),
])
def test_survivors(known, kw, expect):
    out, keys = known
    assert survivors(out, **kw) == [keys[i] for i in expect]


def test_bad_filter_values_are_refused():
    with pytest.raises(ValueError, match="mode must be"):
        Filters(mode="3D")
    with pytest.raises(ValueError, match="min_conf must be"):
        Filters(min_conf=-1)
    with pytest.raises(ValueError, match="min_visible must be"):
        Filters(min_visible=float("nan"))


def test_tracegen_and_foxglove_apply_the_filters(known, tmp_path, capsys):
    pytest.importorskip("mcap_protobuf")
    out, keys = known
    dest = tmp_path / "tg"
    assert export_main(["export", "tracegen", str(out), "-o", str(dest), "--min-visible", "0.8",
                        "--min-conf", "0.5", "--min-arc-length", "0.05"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["samples"] == 1
    assert sorted(p.stem for p in (dest / "vid_a" / "samples").glob("*.npz")) == [keys[0]]
    why = {s["key"]: s["why"] for s in res["skipped"]["vid_a"]}
    assert why[keys[1]].startswith("filtered: visible_frac 0.5")
    assert why[keys[2]].startswith("filtered: conf 0.4")
    assert why[keys[3]].startswith("filtered: arc_length 0")

    from mcap.reader import make_reader

    mc = tmp_path / "a.mcap"
    # chunk 0's first triplet is kept; chunk 1's first (conf 0.4) is not, so its second one shows it
    assert export_main(["export", "foxglove", str(out / "vid_a"), "-o", str(mc), "--min-conf", "0.5"]) == 0
    capsys.readouterr()
    with open(mc, "rb") as fh:
        ids = set()
        from mcap_protobuf.decoder import DecoderFactory

        for _, ch, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/traces"]):
            ids.update(e.id for e in msg.entities)
    assert ids == {keys[0], keys[3]}
    assert export_main(["export", "foxglove", str(out / "vid_a"), "-o", str(mc), "--min-conf", "-2"]) == 2
    assert "min_conf must be" in capsys.readouterr().err
