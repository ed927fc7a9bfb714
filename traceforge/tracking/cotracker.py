"""CoTracker3 (Meta): learned point tracking through occlusions.

Mapping to upstream: the clip becomes ``video`` (1, T, 3, H, W) float in 0..255 and the query grid
``queries`` (1, N, 3) rows ``[t, x, y]`` (t = the point's query frame in the clip; CoTracker
tracks each point forwards and backwards from its own frame, and we keep only the frames from t on). Upstream's predictor
resizes the video to its ``interp_shape`` with ``align_corners=True`` and scales coordinates by
``(W' - 1) / (W - 1)``, i.e. pixel centres at integers, the same convention as TraceForge, and it
returns ``pred_tracks`` (1, T, N, 2) in the input video's pixels and ``pred_visibility`` (1, T, N)
(thresholded at 0.9), which becomes ``conf`` 1.0 where visible (soft visibility, if a model gives it,
is passed through as ``conf``). Each point's query frame is set to its query exactly; points outside the image
are not visible.

A checkpoint whose file name contains "online" (``scaled_online.pth``) runs the online predictor
(``is_first_step`` then windows of ``2 * step`` frames every ``step`` frames, bounded memory); any
other runs the offline predictor (``scaled_offline.pth``) on the whole chunk. CoTracker runs in
float32 (upstream's demos do not use reduced precision).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..config import Config
from ..learned import LearnedConfig, ModelSlot
from ..registry import TRACKERS
from ..types import Clip, Tracks

log = logging.getLogger(__name__)

ENV_WEIGHTS = "TRACEFORGE_COTRACKER_WEIGHTS"


def load_cotracker(path: Path, device: str):
    """The upstream predictor with a local checkpoint (``build_cotracker`` reads the file; no download)."""
    if "online" in path.name:
        from cotracker.predictor import CoTrackerOnlinePredictor as P
    else:
        from cotracker.predictor import CoTrackerPredictor as P
    return P(checkpoint=str(path)).eval().to(device)


def is_online(model) -> bool:
    return type(model).__name__ == "CoTrackerOnlinePredictor" or bool(getattr(model, "online", False))


@TRACKERS.register("cotracker3", requires=("torch", "cotracker"), auto_priority=50,
                   setting=f"{ENV_WEIGHTS} (or learned.cotracker_weights) to a local checkpoint file")
class CoTrackerBackend:
    """CoTracker3: learned tracking of the query grid through occlusions (needs local weights)."""

    def __init__(self, cfg: Config, model=None, learned: LearnedConfig | None = None):
        """``model``: an object with the upstream predictor's call signature, used instead of loading
        weights (tests inject a stand-in). Nothing is loaded or downloaded here."""
        self.cfg = cfg
        self.learned = learned or LearnedConfig.from_env(base=cfg.learned)
        self._slot = ModelSlot("cotracker", "CoTracker3", ENV_WEIGHTS, self.learned.cotracker_weights, self.learned.device,
                               load_cotracker, model)

    def check_ready(self) -> None:
        """Fail before a batch starts when the weights are not there (:class:`MissingWeights`)."""
        self._slot.check()

    def device(self) -> str:
        return self._slot.device()

    def model(self):
        return self._slot.get()

    def track(self, clip: Clip, queries: np.ndarray) -> Tracks:
        import torch

        from .lk import split_queries

        model = self.model()
        dev = self.device()
        T, H, W = clip.frames.shape[:3]
        starts, queries = split_queries(queries, T)
        N = len(queries)
        video = torch.from_numpy(np.ascontiguousarray(clip.frames)).permute(0, 3, 1, 2)[None].float().to(dev)
        q = torch.zeros((1, N, 3), dtype=torch.float32, device=dev)
        q[0, :, 0] = torch.from_numpy(starts.astype(np.float32))
        q[0, :, 1:] = torch.from_numpy(queries)
        with torch.no_grad():
            if is_online(model):
                tr, vi = self._online(model, video, q)
            else:
                tr, vi = model(video, queries=q)
        uv = np.full((T, N, 2), np.nan, np.float32)
        vis = np.zeros((T, N), bool)
        conf = np.zeros((T, N), np.float32)
        n = min(T, tr.shape[1])
        uv[:n] = tr[0, :n].float().cpu().numpy()
        v = vi[0, :n].cpu().numpy()
        vis[:n] = v.astype(bool)
        # Upstream's predictors return visibility already thresholded (bool): conf is then 1.0 where
        # visible. A model that returns soft visibility (0..1) gives it as the confidence.
        conf[:n] = 1.0 if v.dtype == bool else np.clip(v.astype(np.float32), 0.0, 1.0)
        cols = np.arange(N)
        before = np.arange(T)[:, None] < starts[None]  # upstream also tracks backwards: not ours to keep
        uv[before] = np.nan
        vis[before] = False
        uv[starts, cols] = queries
        finite = np.all(np.isfinite(uv), -1)
        inside = finite & (uv[..., 0] >= 0) & (uv[..., 1] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] <= H - 1)
        vis &= inside
        vis[starts, cols] = True
        conf[starts, cols] = 1.0
        return Tracks(uv=uv, vis=vis, tracker="cotracker3", conf=np.where(vis, conf, 0.0).astype(np.float32))

    @staticmethod
    def _online(model, video, q):
        """Upstream's online loop: first step registers the queries, then windows of 2*step frames."""
        step = int(model.step)
        T = video.shape[1]
        model(video_chunk=video[:, : 2 * step], is_first_step=True, queries=q)
        tr = vi = None
        for ind in range(0, max(T - step, 1), step):
            tr, vi = model(video_chunk=video[:, ind: ind + 2 * step])
        return tr, vi
