"""``traceforge report OUT``: how good a processed dataset is, as one self-contained HTML page plus
the same figures' numbers as JSON (``docs/exports.md``).

:func:`collect` gathers the numbers from the manifests and every triplet's measures
(:func:`traceforge.export.filters.triplet_stats`); :mod:`.report_html` draws the figures (matplotlib,
Agg) and the page. The service serves the same page for one job (``GET /v1/jobs/{id}/report``).
"""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from ..schema import read_manifest
from .filters import Filters, iter_triplets

PAPER_SPLIT = {"3d": 0.8, "2d": 0.2}  # the share of 3D / 2D samples the TraceGen paper reports (about)
# The filters the report counts survivors for, each alone, besides the caller's own (docs/exports.md).
PRESETS = (Filters(mode="3d"), Filters(min_visible=0.8), Filters(min_conf=0.5),
           Filters(mode="3d", min_arc_length=0.05), Filters(mode="2d", min_arc_length=20.0))
GALLERY = 12
HIST_BINS = 20


def reason_kind(reason: str | None) -> str:
    """A 2D reason with its numbers blanked, so that reasons of one kind are counted together."""
    return re.sub(r"\d+(\.\d+)?", "#", reason or "(no reason given)")


def _label(f: Filters) -> str:
    parts = [] if f.mode == "any" else [f"--mode {f.mode}"]
    for name in ("min_visible", "min_conf", "min_arc_length"):
        if getattr(f, name):
            parts.append(f"--{name.replace('_', '-')} {getattr(f, name):g}")
    return " ".join(parts) or "(none)"


def _hist(values: list[float], lo: float | None = None, hi: float | None = None) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], np.float64)
    if v.size == 0:
        return {"n": 0, "edges": [], "counts": [], "mean": None, "median": None}
    lo = float(v.min()) if lo is None else lo
    hi = float(v.max()) if hi is None else hi
    counts, edges = np.histogram(v, bins=HIST_BINS, range=(lo, hi if hi > lo else lo + 1.0))
    return {"n": int(v.size), "edges": [round(float(e), 6) for e in edges], "counts": counts.tolist(),
            "mean": round(float(v.mean()), 6), "median": round(float(np.median(v)), 6)}


def gallery_sample(triplets: list, n: int = GALLERY) -> list:
    """Up to ``n`` triplets: the slots shared out among the videos (what a short video cannot use goes
    to the others), each video's picks spread evenly over it, the videos taken in turn."""
    by_video: dict = {}
    for t in triplets:
        by_video.setdefault(t.folder.name, []).append(t)
    share, left = {}, n
    for j, (vid, ts) in enumerate(sorted(by_video.items(), key=lambda kv: len(kv[1]))):
        share[vid] = min(len(ts), left // (len(by_video) - j))
        left -= share[vid]
    picks = [[ts[int(i)] for i in np.linspace(0, len(ts) - 1, share[vid]).round()] for vid, ts in by_video.items()]
    return [p[i] for i in range(max(share.values(), default=0)) for p in picks if i < len(p)]


def collect(out_root: Path | str, filters: Filters | None = None,
            link: Callable[[str, str, str], str] | None = None) -> dict:
    """The report's numbers. ``link(video_id, key, field)`` gives the href of a triplet's file
    (default: a path relative to ``out_root``)."""
    out_root = Path(out_root)
    link = link or (lambda vid, key, fld: f"{vid}/{key}.{fld}")
    triplets = list(iter_triplets(out_root, None, stats=True))
    manifests = {}
    single = (out_root / "manifest.json").exists()
    for p in [out_root] if single else sorted(d for d in out_root.iterdir() if d.is_dir() and not d.name.startswith(".")):
        m = read_manifest(p)
        if m is not None:
            manifests[p.name] = m
    done = {k: m for k, m in manifests.items() if m.get("status") == "done"}
    if not manifests:
        raise ValueError(f"{out_root}: no output folder (no manifest.json in it or its sub-folders)")
    n = len(triplets)
    n3 = sum(t.mode == "3d" for t in triplets)
    chunk_len = [c["frames"][1] - c["frames"][0] for m in done.values() for c in m.get("chunks", [])]
    per_source = []
    for vid, m in manifests.items():
        ts = [t for t in triplets if t.folder.name == vid]
        per_source.append({
            "video_id": vid, "source": m.get("source"), "kind": m.get("kind"), "status": m.get("status"),
            "chunks": m.get("n_chunks", 0), "triplets": m.get("n_triplets", 0), "n_3d": m.get("n_3d", 0),
            "n_2d": m.get("n_2d", 0),
            "visible_frac": round(float(np.mean([t.stats["visible_frac"] for t in ts])), 4) if ts else None,
            "conf": round(float(np.mean([t.stats["conf"] for t in ts])), 4) if ts else None,
            "reason": m.get("reason")})
    rules = list(PRESETS)
    if filters is not None and filters != Filters():
        rules = [*filters.single().values(), filters, *rules]
    kept = []
    for f in dict.fromkeys(rules):
        k = sum(f.rejects(t.mode, t.stats) is None for t in triplets)
        kept.append({"filter": _label(f), "kept": k, "of": n, "frac": round(k / n, 4) if n else None})
    gallery = []
    for t in gallery_sample(triplets):
        vid = t.folder.name
        first = next(c["triplets"][0] for c in done[vid]["chunks"] if c["chunk"] == t.meta["chunk"])
        extras = [f for f in ("trace3d.png", "preview.gif") if (t.folder / f"{first}.{f}").exists()]
        gallery.append({
            "key": t.key, "video_id": vid, "mode": t.mode, "reason": t.meta.get("reason"),
            "_picture": str(t.folder / f"{first}.{extras[0]}") if extras else None, "_rgb": str(t.path("rgb.jpg")),
            "_trace": str(t.path("trace.npy")),
            "stats": {k: (None if v is None else round(v, 4)) for k, v in t.stats.items()},
            "links": {f: link(vid, t.key, f) for f in ("rgb.jpg", "trace.npy", "valid.npy", "json")}
                     | ({"raw": link(vid, *t.meta["raw"]["file"].split(".", 1))} if t.meta.get("raw")
                        else {"raw.npz": link(vid, t.key, "raw.npz")})
                     | {f"chunk {f}": link(vid, first, f) for f in extras}})
    return {
        "videos": {"total": len(manifests), "done": len(done), "failed": len(manifests) - len(done)},
        "chunks": sum(m.get("n_chunks", 0) for m in done.values()), "triplets": n,
        "split": {"3d": n3, "2d": n - n3, "frac_3d": round(n3 / n, 4) if n else None, "paper": PAPER_SPLIT},
        "reasons_2d": dict(Counter(reason_kind(t.meta.get("reason")) for t in triplets if t.mode == "2d").most_common()),
        "distributions": {
            "visible_frac": _hist([t.stats["visible_frac"] for t in triplets], 0.0, 1.0),
            "conf": _hist([t.stats["conf"] for t in triplets], 0.0, 1.0),
            "chunk_length_frames": _hist(chunk_len),
            "arc_length_3d_m": _hist([t.stats["arc_length"] for t in triplets if t.mode == "3d"]),
            "arc_length_2d_px": _hist([t.stats["arc_length"] for t in triplets if t.mode == "2d"]),
            "depth_fill": _hist([t.stats["depth_fill"] for t in triplets], 0.0, 1.0)},
        "per_source": per_source, "filters": kept, "gallery": gallery}


def public(data: dict) -> dict:
    """The numbers without the local file paths (keys starting with ``_``): what the JSON holds."""
    return {**data, "gallery": [{k: v for k, v in g.items() if not k.startswith("_")} for g in data["gallery"]]}


def write_report(out_root: Path | str, html_path: Path | str | None = None, filters: Filters | None = None) -> dict:
    """Write the page (default ``OUT/report.html``) and ``<name>.json`` beside it; returns their paths.
    The gallery's links are relative to the page."""
    import os

    from .report_html import render

    out_root = Path(out_root)
    html_path = Path(html_path) if html_path else out_root / "report.html"
    html_path.parent.mkdir(parents=True, exist_ok=True)
    rel = Path(os.path.relpath(out_root.resolve(), html_path.resolve().parent))
    single = (out_root / "manifest.json").exists()  # OUT/<video_id> itself
    data = collect(out_root, filters,
                   link=lambda vid, key, fld: (rel if single else rel / vid).joinpath(f"{key}.{fld}").as_posix())
    html_path.write_text(render(data, title=f"TraceForge report: {out_root.resolve().name}"))
    json_path = html_path.with_suffix(".json")
    json_path.write_text(json.dumps(public(data), indent=2) + "\n")
    return {"html": str(html_path), "json": str(json_path), "triplets": data["triplets"]}
