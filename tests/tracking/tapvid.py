"""TAP-Vid point-tracking metrics (Doersch et al., 2022), as its reference evaluation defines them.

Per pair (frame, point) with known ground truth, excluding each point's query frame:

* occlusion accuracy: predicted visibility equals ground-truth visibility;
* ``delta_avg``: over the thresholds 1, 2, 4, 8, 16 px at 256 px width (scaled to the image width),
  the fraction of ground-truth-visible pairs predicted within the threshold, averaged;
* Average Jaccard: per threshold, true positives (visible in both and within the threshold) over
  ground-truth visible pairs plus false positives (predicted visible but not visible in the ground
  truth, or too far), averaged over the thresholds.
"""

from __future__ import annotations

import numpy as np

THRESHOLDS_256 = (1, 2, 4, 8, 16)


def tapvid_metrics(uv: np.ndarray, vis: np.ndarray, gt_uv: np.ndarray, gt_vis: np.ndarray, width: int,
                   known: np.ndarray | None = None, query_t: np.ndarray | None = None) -> dict:
    """uv, gt_uv (T, N, 2); vis, gt_vis (T, N) bool; ``known`` (T, N): pairs with ground truth;
    ``query_t`` (N,): query frames (default 0), left out. Returns the metrics and counts."""
    T, N = vis.shape
    known = np.ones((T, N), bool) if known is None else known.copy()
    qt = np.zeros(N, np.int64) if query_t is None else np.asarray(query_t)
    known[qt, np.arange(N)] = False
    gv = gt_vis & known
    pv = vis & known
    dist = np.linalg.norm(np.nan_to_num(uv, nan=1e9) - gt_uv, axis=-1)
    within, jac = [], []
    for d in THRESHOLDS_256:
        close = dist < d * width / 256.0
        within.append((close & gv).sum() / max(gv.sum(), 1))
        tp = (close & gv & pv).sum()
        fp = (pv & ~(gv & close)).sum()
        jac.append(tp / max(gv.sum() + fp, 1))
    return {"delta_avg": float(np.mean(within)), "aj": float(np.mean(jac)),
            "oa": float((vis == gt_vis)[known].mean()) if known.any() else float("nan"),
            "tracked": float(pv[gv].mean()) if gv.any() else float("nan"),
            "median_px": float(np.median(dist[gv & pv])) if (gv & pv).any() else float("nan"),
            "pairs": int(gv.sum())}
