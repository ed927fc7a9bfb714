"""A chunk's raw arrays, stored once (contract v3), and the reader of one triplet's raw arrays (v2 and v3).

Contract v2 wrote ``<key>.raw.npz`` per triplet. v3 writes one ``<first key>.chunk_raw.npz`` per chunk
(a field of its first triplet, like ``start.jpg``), and each triplet's JSON says where its rows are:
``raw: {file, rows: [a, b], rows_3d: [c, d] or null}``. In the file:

* ``frames`` (R,), ``uv`` (R, N, 2), ``vis`` (R, N), ``conf`` (R, N) and any further per-point array of
  the tracker: the triplets' own arrays (frames f..e-1, their own N points) stacked along the first
  axis; triplet rows ``[a, b)``;
* ``uvz_ref`` (R3, N, 3) and ``cam_from_ref`` (R3, 4, 4): rows ``[c, d)``, only for triplets whose
  arrays are not the 2D ones. A 2D triplet's ``uvz_ref`` is ``(u, v)`` where visible, NaN elsewhere,
  Z NaN, and its ``cam_from_ref`` NaN: both follow from ``uv`` and ``vis``, so they are rebuilt on
  read. The writer stores them whenever a triplet's arrays differ from that by a single bit, so the
  information is exactly v2's.

Why: the 2D triplets' ``uvz_ref`` repeated ``uv`` (about 40% of a v2 ``raw.npz``), and one file a
chunk is one object to write and fetch instead of one per triplet (object stores charge by request).
"""

from __future__ import annotations

import io
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .schema import CHUNK_RAW
_LIFTED = ("uvz_ref", "cam_from_ref")  # kept only for triplets where they are not the 2D ones


def two_d_arrays(uv: np.ndarray, vis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 2D triplet's ``uvz_ref`` and ``cam_from_ref``, as :func:`traceforge.lift.image_space` and
    :func:`traceforge.assemble.make_triplet` make them."""
    T, N = vis.shape
    uvz = np.full((T, N, 3), np.nan, np.float32)
    uvz[..., :2] = np.where(vis[..., None], uv, np.nan)
    return uvz, np.full((T, 4, 4), np.nan)


def _derivable(raw: dict[str, np.ndarray]) -> bool:
    uvz, cams = two_d_arrays(raw["uv"], raw["vis"])
    return all(a in raw for a in _LIFTED) and raw["uvz_ref"].dtype == uvz.dtype and \
        np.array_equal(raw["uvz_ref"], uvz, equal_nan=True) and raw["cam_from_ref"].dtype == cams.dtype and \
        np.isnan(raw["cam_from_ref"]).all() and raw["cam_from_ref"].shape == cams.shape


def pack_chunk(raws: list[dict[str, np.ndarray]]) -> tuple[dict[str, np.ndarray], list[dict]]:
    """The chunk file's arrays for these triplets' raw arrays, and each triplet's ``raw`` location
    (without ``file``)."""
    names = [n for n in raws[0] if n not in _LIFTED]
    if any([n for n in r if n not in _LIFTED] != names for r in raws):
        raise ValueError("a chunk's triplets must have the same raw arrays")
    rows, rows_3d, lifted, a, c = [], [], [], 0, 0
    for r in raws:
        n = len(r["frames"])
        rows.append([a, a + n])
        a += n
        if _derivable(r):
            rows_3d.append(None)
        else:
            lifted.append(r)
            rows_3d.append([c, c + n])
            c += n
    data = {n: np.concatenate([r[n] for r in raws]) for n in names}
    for n in _LIFTED:
        if lifted:
            data[n] = np.concatenate([r[n] for r in lifted])
    return data, [{"rows": x, "rows_3d": y} for x, y in zip(rows, rows_3d)]


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    b = io.BytesIO()
    np.savez_compressed(b, **arrays)
    return b.getvalue()


_CACHE: OrderedDict[tuple, dict[str, np.ndarray]] = OrderedDict()
_CACHE_SIZE = 2  # readers go chunk by chunk: the chunk in hand (and one more) is decompressed once


def _chunk_arrays(path: Path) -> dict[str, np.ndarray]:
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)  # a rewritten file is read again
    if key not in _CACHE:
        with np.load(path) as z:
            _CACHE[key] = {n: z[n] for n in z.files}
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    _CACHE.move_to_end(key)
    return _CACHE[key]


def read_raw(folder: Path, key: str, meta: dict) -> dict[str, np.ndarray]:
    """One triplet's raw arrays (``frames, uv, vis, conf, ..., uvz_ref, cam_from_ref``), from a v2
    ``<key>.raw.npz`` or its rows of a v3 chunk file (``meta["raw"]``)."""
    loc = meta.get("raw")
    if not loc:  # contract v2
        with np.load(Path(folder) / f"{key}.raw.npz") as z:
            return {n: z[n] for n in z.files}
    data = _chunk_arrays(Path(folder) / loc["file"])
    a, b = loc["rows"]
    out = {n: v[a:b] for n, v in data.items() if n not in _LIFTED}
    if loc.get("rows_3d"):
        c, d = loc["rows_3d"]
        out.update({n: data[n][c:d] for n in _LIFTED})
    else:
        out["uvz_ref"], out["cam_from_ref"] = two_d_arrays(out["uv"], out["vis"])
    return out
