"""Quality filters shared by every export and the report, and the iterator over an OUT folder's triplets.

Each triplet is measured once (:func:`triplet_stats`):

- ``visible_frac``: the fraction of (point, frame) pairs of ``raw.npz`` whose ``vis`` is True, over the
  triplet's source frames ``[f, e)`` (the pipeline records the same number as ``quality.visible_frac``).
- ``conf``: the mean of ``raw.npz`` ``conf`` over the visible pairs (0 when none is visible).
- ``arc_length``: how far the moving part travels along the **retimed** trace: the mean path length
  of the 5% most-moving points (the retimer's own measure, :func:`traceforge.retime.shared_arc_length`),
  over steps valid at both ends. Metres for a 3D triplet (u, v, Z lifted with K), pixels for a 2D one.
- ``depth_fill``: ``quality.depth_fill_ref``, the fraction of grid points with depth in the reference
  frame (None when the pipeline did not measure it).

A :class:`Filters` keeps a triplet when its mode matches (``3d``, ``2d`` or ``any``) and every measure
is at least its minimum. The minima default to 0, which keeps everything.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from ..rawfile import read_raw
from ..schema import TripletMeta, read_manifest

log = logging.getLogger(__name__)
TOP_FRAC = 0.05  # the retimer's default share of most-moving points (RetimeConfig.top_frac)


@dataclass(frozen=True)
class Filters:
    mode: str = "any"
    min_visible: float = 0.0
    min_conf: float = 0.0
    min_arc_length: float = 0.0

    def __post_init__(self):
        if self.mode not in ("3d", "2d", "any"):
            raise ValueError(f"mode must be '3d', '2d' or 'any', not {self.mode!r}")
        for name in ("min_visible", "min_conf", "min_arc_length"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, not {v!r}")

    def rejects(self, mode: str, stats: dict) -> str | None:
        """Why the triplet is dropped (the first failing rule), or None when it is kept."""
        if self.mode != "any" and mode != self.mode:
            return f"mode {mode} (wanted {self.mode})"
        for name, key in (("min_visible", "visible_frac"), ("min_conf", "conf"), ("min_arc_length", "arc_length")):
            lo = getattr(self, name)
            if lo > 0 and stats[key] < lo:
                return f"{key} {stats[key]:.3g} < {lo:g}"
        return None

    @property
    def measured(self) -> bool:
        """Whether a rule needs the triplet's arrays (anything beyond the mode)."""
        return bool(self.min_visible or self.min_conf or self.min_arc_length)

    def check(self, folder: Path, key: str, meta: dict) -> str | None:
        """:meth:`rejects` for a triplet on disk, reading its arrays only when a rule needs them."""
        if self.mode != "any" and meta["mode"] != self.mode:
            return f"mode {meta['mode']} (wanted {self.mode})"
        return self.rejects(meta["mode"], triplet_stats(folder, key, meta)) if self.measured else None

    def single(self) -> dict[str, "Filters"]:
        """Each active rule alone (for the report's "kept by each filter" table)."""
        out = {}
        if self.mode != "any":
            out[f"mode {self.mode}"] = Filters(mode=self.mode)
        for name in ("min_visible", "min_conf", "min_arc_length"):
            if getattr(self, name) > 0:
                out[f"{name.replace('_', '-')} {getattr(self, name):g}"] = Filters(**{name: getattr(self, name)})
        return out


@dataclass
class Triplet:
    """One triplet of a done output folder: where it is, its manifest entry, its JSON and its measures."""

    folder: Path
    key: str
    entry: dict
    meta: dict
    stats: dict = field(default_factory=dict)

    @property
    def mode(self) -> str:
        return self.meta["mode"]

    def path(self, fld: str) -> Path:
        return self.folder / f"{self.key}.{fld}"


def arc_length(trace: np.ndarray, valid: np.ndarray, mode: str, K) -> float:
    """See the module docstring: metres (3D, lifted with K) or pixels (2D) along the retimed trace."""
    from ..retime import shared_arc_length

    tr = np.asarray(trace, np.float64)
    if mode == "3d" and K is not None:
        from ..preview import trace_xyz

        pts = trace_xyz(tr, valid, K)
    else:
        pts = tr[..., :2]
    ok = np.asarray(valid, bool) & np.all(np.isfinite(pts), -1)
    if pts.shape[1] < 2:
        return 0.0
    S = shared_arc_length(np.swapaxes(np.nan_to_num(pts), 0, 1), ok.T, TOP_FRAC)
    return float(S[-1])


def triplet_stats(folder: Path, key: str, meta: dict) -> dict:
    """The measures of the module docstring, read from the triplet's files."""
    raw = read_raw(folder, key, meta)
    vis = np.asarray(raw["vis"], bool)
    conf = np.asarray(raw["conf"], np.float64) if "conf" in raw else vis.astype(np.float64)
    trace = np.load(folder / f"{key}.trace.npy")
    valid = np.load(folder / f"{key}.valid.npy")
    fill = (meta.get("quality") or {}).get("depth_fill_ref")
    return {"visible_frac": float(vis.mean()) if vis.size else 0.0,
            "conf": float(conf[vis].mean()) if vis.any() else 0.0,
            "arc_length": arc_length(trace, valid, meta["mode"], meta.get("K")),
            "depth_fill": None if fill is None else float(fill)}


def video_folders(out_root: Path) -> list[Path]:
    """The done ``OUT/<video_id>`` folders (contract v2 or v3: both list ``triplets``), sorted;
    ``out_root`` may itself be one."""
    out_root = Path(out_root)
    cands = [out_root] if (out_root / "manifest.json").exists() else sorted(
        p for p in out_root.iterdir() if p.is_dir() and not p.name.startswith("."))
    done = []
    for p in cands:
        m = read_manifest(p)
        if m is None or m.get("status") != "done":
            continue
        if "triplets" not in m:
            raise ValueError(f"{p}: not a storage-contract v2/v3 output (re-run `traceforge process`)")
        done.append(p)
    return done


def iter_triplets(out_root: Path, filters: Filters | None = None, stats: bool = True) -> Iterator[Triplet]:
    """Every triplet of the done folders under ``out_root`` (manifest order) that ``filters`` keeps.

    ``stats=False`` skips reading the arrays (only possible without filters on measures)."""
    filters = filters or Filters()
    need = stats or filters.measured
    for folder in video_folders(out_root):
        for entry in read_manifest(folder)["triplets"]:
            key = entry["key"]
            meta = TripletMeta.model_validate(json.loads((folder / f"{key}.json").read_text())).model_dump()
            if filters.mode != "any" and meta["mode"] != filters.mode:
                continue
            t = Triplet(folder, key, entry, meta, triplet_stats(folder, key, meta) if need else {})
            why = filters.rejects(t.mode, t.stats) if need else None
            if why:
                log.debug("%s dropped: %s", key, why)
                continue
            yield t


def add_filter_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("quality filters (docs/exports.md)")
    g.add_argument("--mode", choices=["3d", "2d", "any"], default="any", help="keep only 3D or 2D triplets")
    g.add_argument("--min-visible", type=float, default=0.0, metavar="F",
                   help="fraction of (point, frame) pairs visible in raw.npz vis")
    g.add_argument("--min-conf", type=float, default=0.0, metavar="X", help="mean raw.npz conf over visible pairs")
    g.add_argument("--min-arc-length", type=float, default=0.0, metavar="M",
                   help="arc length of the most-moving points' retimed trace: metres (3D), pixels (2D)")


def filters_from_args(args: argparse.Namespace) -> Filters:
    return Filters(mode=args.mode, min_visible=args.min_visible, min_conf=args.min_conf,
                   min_arc_length=args.min_arc_length)
