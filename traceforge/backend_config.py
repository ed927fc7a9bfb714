"""Settings of individual backends (the colmap backend, the learned ones), part of
:class:`traceforge.config.Config`.

Kept apart from the backends themselves so that reading a config never imports a backend; it
imports only the leaf modules :mod:`.checks` and :mod:`.env`, so no settings module imports another
in a cycle.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, fields
from typing import Any, Literal

from .checks import ConfigError, check_value
from .env import PREFIX, env_value


@dataclass
class ColmapConfig:
    """RGB-only structure from motion (the "colmap" camera backend)."""

    downscale: int = -1
    """Feature tracks run at 1/2^k resolution; -1: full resolution up to 400 px long side, else half."""
    max_tracks: int = 600
    """Corner tracks kept alive (re-detected at keyframes)."""
    min_corner_distance: int = 10
    """Minimum spacing of detected corners, full-resolution pixels."""
    lk_window: int = 15
    """Lucas-Kanade window side of the feature tracks (at the tracking resolution), pixels."""
    fb_max_px: float = 1.0
    """Forward-backward error above which a feature track ends, full-resolution pixels."""
    keyframe_px: float = 12.0
    """A keyframe starts when tracks moved this far (median) since the last one, full-resolution pixels."""
    keyframe_min_survive: float = 0.6
    """... or when fewer than this fraction of the last keyframe's tracks survive."""
    focal_prior: float = 1.2
    """Initial focal length without given K, times the long image side (refined by bundle adjustment)."""
    ransac_px: float = 1.5
    """RANSAC threshold of the essential matrix and triangulation acceptance, pixels."""
    min_frames: int = 8
    """Chunks shorter than this are not reconstructed (2D)."""
    min_init_points: int = 40
    """Features needed in the reference frame and inliers of the two-view initialisation."""
    init_parallax_deg: float = 3.0
    """The initial pair is the first keyframe with at least this median triangulation angle..."""
    min_parallax_deg: float = 1.0
    """... and a chunk whose best pair has less is not 3D (no parallax)."""
    max_homography_ratio: float = 0.95
    """A pair a homography explains this well (with little parallax) is rotation only: not 3D."""
    min_tri_angle_deg: float = 1.0
    """Sparse points need at least this triangulation angle."""
    min_pnp_points: int = 20
    """PnP of a frame needs this many inliers."""
    max_pnp_points: int = 1600
    """The frames between the SfM frames are registered by PnP of at most this many static grid points
    (an even subset of all query grids' points: with 47 grids, 15,000 points cost 7x as much for the same pose)."""
    ba_every: int = 5
    """Bundle adjustment after this many newly registered keyframes (and a global one at the end)."""
    max_point_reproj_px: float = 2.0
    """Sparse points with an observation further than this after bundle adjustment are dropped."""
    max_frame_reproj_px: float = 1.5
    """A frame whose median PnP reprojection error is above this has no pose, pixels."""
    min_registered: float = 0.9
    """Fraction of frames needing a pose for the chunk to be 3D."""
    max_ba_reproj_px: float = 1.0
    """Median reprojection error of the adjusted points above which the chunk is not 3D, pixels."""
    point_reproj_px: float = 2.5
    """A grid track is static when its triangulated point reprojects within this (pixels)..."""
    static_inlier_frac: float = 0.8
    """... in at least this fraction of its frames (re-triangulated on those; long tracks drift)..."""
    static_max_px: float = 10.0
    """... and within this in all of them (a moving object's track leaves the model by tens of pixels)."""
    moving_prefix_px: float = 1.0
    """A moving point's static prefix ends where its prefix triangulation reprojects worse than this
    (pixels; a looser test lets the first frames of the motion bias the depth)."""
    moving_iters: int = 0
    """Alternations of the moving cluster's per-frame motion and its points' re-triangulation from all
    their inlier frames (0: the prefix triangulation is kept; 2 gains ~0.3 % on the test orbit, costs ~1 s)."""
    frame_stride: int = -1
    """Structure from motion (feature tracks, keyframes) on every k-th frame, the rest by PnP of the
    static grid points; -1: about 10 frames per second (at most T / 24)."""
    point_min_angle_deg: float = 1.0
    """Grid-track triangulations with a smaller angle use the dense reference depth instead."""
    stereo_neighbours: int = 3
    """Posed neighbours of the reference frame for plane-sweep stereo."""
    stereo_angle_deg: float = 4.0
    """Target viewing-angle step between the stereo neighbours (the first at this, then 2x, 3x...)."""
    stereo_downscale: int = 1
    """Plane sweep runs at 1/2^k resolution."""
    stereo_planes: int = 64
    """Depth hypotheses (even in inverse depth) of the reference frame's sweep."""
    stereo_query_planes: int = 48
    """... and of every other query frame's (its depth.png only; the grid-point depth uses the reference
    frame's): a quarter of the sweep's cost less; on the test orbit their depth.png error is 0.54-0.62 %
    of depth (64 planes: 0.51-0.57 %; 32: 0.60-0.75 %)."""
    stereo_window: int = 7
    """ZNCC window side at the sweep resolution, pixels."""
    stereo_min_score: float = 0.6
    """Mean ZNCC below which a dense depth is dropped."""
    stereo_min_texture: float = 0.01
    """Reference patch standard deviation (0-1 grey) below which a dense depth is dropped."""


@dataclass
class LearnedConfig:
    """Settings of the learned backends (environment variables ``TRACEFORGE_<FIELD>``, upper case)."""

    vggt_weights: str | None = None
    """Local VGGT checkpoint (``model.pt`` or ``.safetensors``); env ``TRACEFORGE_VGGT_WEIGHTS``."""
    cotracker_weights: str | None = None
    """Local CoTracker3 checkpoint; a file name containing "online" selects the online predictor.
    Env ``TRACEFORGE_COTRACKER_WEIGHTS``."""
    device: str = "auto"
    """"auto" (CUDA when available, else CPU with a warning), "cuda", "cuda:1", "cpu"; env ``TRACEFORGE_DEVICE``."""
    dtype: Literal["auto", "bfloat16", "bf16", "float16", "fp16", "float32", "fp32"] = "auto"
    """"auto" (bf16 on Ampere+ GPUs, fp16 on older GPUs, fp32 on CPU), "bfloat16", "float16" or
    "float32"; env ``TRACEFORGE_DTYPE``."""
    window: int = 48
    """Frames per VGGT forward pass (bounds GPU memory; longer chunks run in overlapping windows);
    env ``TRACEFORGE_WINDOW``."""
    overlap: int = 8
    """Frames shared by consecutive VGGT windows, used to join them by a similarity fit; env
    ``TRACEFORGE_OVERLAP``."""
    conf_threshold: float = 1.5
    """VGGT depth confidence (``depth_conf``, >= 1 by construction) below which depth is invalid (0);
    env ``TRACEFORGE_CONF_THRESHOLD``."""
    metric_sigma_px: float = 25.0
    """Gaussian sigma, in video pixels, of the smoothed sensor/predicted depth ratio map used for
    metric alignment; env ``TRACEFORGE_METRIC_SIGMA_PX``."""

    @classmethod
    def from_env(cls, environ: dict | None = None, base: "LearnedConfig | None" = None) -> "LearnedConfig":
        """``base`` (the config file's values, else defaults) with the environment's values on top."""
        hints = typing.get_type_hints(cls)
        kw: dict[str, Any] = {} if base is None else {f.name: getattr(base, f.name) for f in fields(cls)}
        for f in fields(cls):
            name = PREFIX + f.name.upper()
            kind = type(f.default) if f.default is not None else str
            value = env_value(name, kind, None, environ)
            if value is not None:
                kw[f.name] = check_value(hints[f.name], value, f"environment variable {name}")
        cfg = cls(**kw)
        if cfg.window < 2 or not (1 <= cfg.overlap < cfg.window):
            raise ConfigError(f"TRACEFORGE_WINDOW/TRACEFORGE_OVERLAP: need window >= 2 and 1 <= overlap < window "
                             f"(got {cfg.window}, {cfg.overlap})")
        return cfg
