"""Tile mosaics of many points from many reference frames, built in one pass (:mod:`._patch`).

A frame's live query grids each have their own reference frame, and on a long chunk each holds few
points that need work (those of what moves). Built grid by grid, the mosaics, statistics and
scores were a few dozen NumPy calls per grid and per alignment pass, and those calls' fixed cost
was most of the alignment's time (on ``03_blocks.mp4``, about 20 grids of about 30 points a frame).
Here the points of all grids share one layout: each grid's tiles fill rows of their own (a band),
so a grid's tiles are cut from its reference frame by one ``cv2.remap`` over its band, and every
statistic after that is one call over all of them. A tile's pixels are those it had alone (same
sampling coordinates, same image); only the order of the floating-point sums over a tile may differ
with the layout.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

MAX_ROWS = 32766  # cv2.remap's limit on a map's rows (SHRT_MAX - 1)
# Padding on a band's last row worth a cv2.remap call of its own to leave it out, pixels (a call's
# fixed cost is about that many pixels' sampling). An LK mosaic is 14-33 tiles wide and a live
# grid has a few dozen points to align, so half of its tiles were padding (03_blocks.mp4).
SKIP_PX = 1024


def _square(n: int) -> int:
    return max(1, int(np.ceil(np.sqrt(n))))


@dataclass(frozen=True)
class Layout:
    """Where each of N points' tiles lies in a mosaic of ``rows`` x ``cols`` tiles: ``slot`` (N,) its
    tile (row-major), the groups' bands ``bands`` ((group, first row, end row, tiles), in group
    order: a band's tiles fill its rows but the last)."""

    slot: np.ndarray
    rows: int
    cols: int
    bands: tuple[tuple[int, int, int, int], ...]

    @classmethod
    def of(cls, gid: np.ndarray | None, n: int, cols: int | None = None) -> "Layout":
        """The layout of ``n`` points of groups ``gid`` (N,) (None: one group), each group's tiles in
        point order on rows of their own, ``cols`` to a row (default: about a square per group)."""
        if gid is None or n == 0:
            cols = cols or _square(n)
            rows = -(-n // cols)
            return cls(np.arange(n), rows, cols, ((0, 0, rows, n),) if n else ())
        gid = np.asarray(gid)
        order = np.argsort(gid, kind="stable")
        g = gid[order]
        # np.unique of the sorted ids, without its fixed cost (a layout is made a few dozen times a frame)
        start = np.flatnonzero(np.concatenate([[True], g[1:] != g[:-1]]))
        groups, count = g[start], np.diff(np.append(start, len(g)))
        cols = cols or _square(int(np.ceil(n / len(groups))))
        grows = -(-count // cols)
        first = np.concatenate([[0], np.cumsum(grows)[:-1]])
        slot = np.empty(n, np.int64)
        rank = np.arange(n) - np.repeat(start, count)  # each point's place within its group
        slot[order] = np.repeat(first, count) * cols + rank
        bands = tuple(zip(groups.tolist(), first.tolist(), (first + grows).tolist(), count.tolist()))
        return cls(slot, int(grows.sum()), cols, bands)

    def spread(self, v: np.ndarray) -> np.ndarray:
        """Per-point values (N, ...) as per-tile values (rows cols, ...), zeros on padding tiles."""
        out = np.zeros((self.rows * self.cols,) + v.shape[1:], v.dtype)
        out[self.slot] = v
        return out


def maps(layout: Layout, centres: np.ndarray, r: int, A: np.ndarray | None, extra: int = 0
         ) -> tuple[np.ndarray, np.ndarray]:
    """Sampling maps (rows S, cols S) of tiles (S = 2 r + 1 + ``extra``: offsets -r .. r + extra)
    around ``centres`` (N, 2) in ``layout``, optionally through per-point maps ``A`` (N, 2, 2) of
    the offsets. Built in the layout directly: a wide mosaic remaps about 2.5x faster than a column
    of tiles."""
    rows, cols, s = layout.rows, layout.cols, 2 * r + 1 + extra
    o = np.arange(-r, r + 1 + extra, dtype=np.float32)
    ox, oy = o[None, None, None, :], o[None, :, None, None]
    c = layout.spread(np.asarray(centres, np.float32)).reshape(rows, 1, cols, 1, 2)
    cx, cy = c[..., 0], c[..., 1]
    if A is None:
        mx = np.broadcast_to(cx + ox, (rows, s, cols, s))
        my = np.broadcast_to(cy + oy, (rows, s, cols, s))
    else:
        a = layout.spread(np.asarray(A, np.float32)).reshape(rows, 1, cols, 1, 2, 2)
        mx = cx + a[..., 0, 0] * ox + a[..., 0, 1] * oy
        my = cy + a[..., 1, 0] * ox + a[..., 1, 1] * oy
    return (np.ascontiguousarray(mx).reshape(rows * s, cols * s),
            np.ascontiguousarray(my).reshape(rows * s, cols * s))


def _runs(layout: Layout, s: int, one: bool) -> list[tuple[int | None, int, int, int]]:
    """``(group, first row, end row, tiles a row)`` runs of a mosaic of S = ``s`` pixel tiles to
    sample: each band's rows, with its last row's padding left out where that is at least
    :data:`SKIP_PX`; from ``one`` image, the runs of whole rows joined."""
    out: list = []
    for g, a, b, n in layout.bands:
        g = None if one else g
        tail = n - (b - 1 - a) * layout.cols  # tiles on the band's last row
        parts = [(g, a, b, layout.cols)]
        if (layout.cols - tail) * s * s >= SKIP_PX:
            parts = [(g, a, b - 1, layout.cols)] * (b - 1 > a) + [(g, b - 1, b, tail)]
        for part in parts:
            if out and one and out[-1][3] == part[3] == layout.cols and out[-1][2] == part[1]:
                out[-1] = (None, out[-1][1], part[2], layout.cols)
            else:
                out.append(part)
    return out


def remap(imgs: np.ndarray | Mapping[int, np.ndarray], layout: Layout, mx: np.ndarray, my: np.ndarray
          ) -> np.ndarray:
    """The mosaic (rows S, cols S) sampled with maps ``mx``, ``my`` (bilinear, border replicated):
    from one image, or band by band from ``imgs[group]`` (one image a group, by group id). Padding
    tiles are zeros or sampled (:data:`SKIP_PX`): no tile's pixels depend on another's."""
    s = mx.shape[0] // max(layout.rows, 1)
    one = isinstance(imgs, np.ndarray)
    out = np.zeros(mx.shape, imgs.dtype if one else imgs[layout.bands[0][0]].dtype if layout.bands else np.uint8)
    step = max(1, MAX_ROWS // s)  # tile rows a call: cv2.remap takes maps of fewer than 32767 rows
    for g, a, b, w in _runs(layout, s, one):
        for i in range(a, b, step):
            band = (slice(i * s, min(b, i + step) * s), slice(0, w * s))
            cv2.remap(imgs if one else imgs[g], mx[band], my[band], cv2.INTER_LINEAR, dst=out[band],
                      borderMode=cv2.BORDER_REPLICATE)
    return out


def mosaic(imgs: np.ndarray | list[np.ndarray], layout: Layout, centres: np.ndarray, r: int,
           A: np.ndarray | None = None) -> np.ndarray:
    """Tiles of radius r around ``centres`` (N, 2) (through ``A`` when given) in ``layout``, from one
    image or each group's own (:func:`remap`), as a (rows, S, cols, S) float32 stack: point k's tile
    is ``[slot // cols, :, slot % cols, :]`` with ``slot = layout.slot[k]``; padding tiles are junk.
    Every tile statistic reads this layout, so no tile is ever copied out."""
    mx, my = maps(layout, centres, r, A)
    s = 2 * r + 1
    return remap(imgs, layout, mx, my).reshape(-1, s, layout.cols, s).astype(np.float32)


def per_point(stack: np.ndarray, layout: Layout) -> np.ndarray:
    """A (rows, S, cols, S) mosaic stack's tiles as (N, S, S), in point order (copied)."""
    rows, s, cols, _ = stack.shape
    return stack.transpose(0, 2, 1, 3).reshape(rows * cols, s, s)[layout.slot]
