"""What a job submitted to the service may set in its ``options.config``: an explicit allow-list.

A job's submitter chooses how their video is cut and traced (chunking, thresholds, retiming, previews).
Everything else belongs to whoever runs the workers and comes from the worker's own ``--config`` file
and environment: endpoints and model names (``instructions``), environment-variable names, file paths
(``learned``), resource limits (feature counts, stereo planes, bundle-adjustment cadence), and the
shape of the storage contract (``track.grid``, ``retime.steps``). A key outside the list is refused
with an error naming it, at upload (422) and again by the worker, so a job queued by an older server
cannot slip past either.

Each entry is ``(type, low, high)`` for numbers (inclusive bounds, finite), ``bool``, or a tuple of
allowed strings. Plain Python only: the API process validates with it and must not load numpy.
docs/service.md lists the same keys; ``tests/service/test_service_options.py`` checks that it does.
"""

from __future__ import annotations

import math
from typing import Any

from .config import ConfigError
from .registry import chunker_names

Spec = Any  # (int|float, lo, hi) | bool | tuple[str, ...] | a function returning the choices

_PX = (float, 0.0, 1000.0)
_FRAC = (float, 0.0, 1.0)
_DEG = (float, 0.0, 90.0)
_SECONDS = (float, 0.0, 3600.0)
_FRAMES = (int, 1, 100_000)

JOB_SETTABLE: dict[str, dict[str, Spec]] = {
    "chunk": {"method": chunker_names, "window": (int, 2, 100_000), "stride": (int, 0, 100_000),
              "min_frames": _FRAMES, "query_stride": (int, 0, 100_000), "query_min_frames": (int, 2, 100_000)},
    "events": {
        "step_s": _SECONDS, "fb_max_px": _PX, "min_eig": (float, 0.0, 1.0), "min_points": (int, 1, 100_000),
        "ransac_px": _PX, "residual_px": _PX, "epipolar_px": _PX, "parallax_ratio": (float, 0.0, 1000.0),
        "smooth_s": _SECONDS, "high": _FRAC, "low": _FRAC, "min_event_s": _SECONDS, "merge_gap_s": _SECONDS,
        "pad_s": _SECONDS, "min_chunk_s": _SECONDS, "max_chunk_s": _SECONDS, "split_overlap_s": _SECONDS,
    },
    "track": {"lk_window": (int, 3, 63), "lk_levels": (int, 0, 6), "fb_max_px": _PX, "ref_refine": bool,
              "ref_max_shift_px": _PX, "max_patch_error": (float, 0.0, 255.0),
              "search_px": (int, 0, 64), "refind_px": (int, 0, 128), "jacobian_px": (float, 0.5, 64.0),
              "min_texture": (float, 0.0, 255.0), "ncc_pin": (float, -1.0, 1.0), "ncc_occluded": (float, -1.0, 1.0),
              "ncc_centre_back": (float, -1.0, 1.01), "ncc_side_back": (float, -1.0, 1.01),
              "anchor_inliers": (int, 0, 1000), "flat_mean_change": (float, 0.0, 255.0),
              "flat_sd_rise": (float, 0.0, 255.0), "carried_conf": _FRAC, "pinned_conf": _FRAC,
              "model_outlier_px": _PX, "model_reach_px": _PX},
    "camera": {
        "depth_min": (float, 0.0, 1000.0), "depth_max": (float, 0.0, 1000.0), "depth_edge_tol": _FRAC,
        "ransac_px": _PX, "min_inliers": (int, 3, 10_000), "max_reproj_px": _PX, "keyframe_every": (int, 1, 1000),
        "keyframe_min_tracked": (int, 3, 10_000), "min_good_frames": _FRAC, "min_depth_fill": _FRAC,
        "depth_fallback_mm": (float, 0.0, 100.0), "depth_edge_margin_px": (int, 0, 50),
        "rolling_shutter_s": (float, 0.0, 0.2), "depth_rolling_shutter_s": (float, 0.0, 0.2), "depth_timing": bool,
    },
    "retime": {"mode": ("spread", "interval"), "top_frac": _FRAC, "interval": (float, 1e-4, 1.0)},
    "output": {"previews": bool, "jpeg_quality": (int, 1, 100)},
    "colmap": {
        "keyframe_px": _PX, "keyframe_min_survive": _FRAC, "ransac_px": _PX, "init_parallax_deg": _DEG,
        "min_parallax_deg": _DEG, "max_homography_ratio": _FRAC, "min_tri_angle_deg": _DEG,
        "max_point_reproj_px": _PX, "max_frame_reproj_px": _PX, "min_registered": _FRAC,
        "max_ba_reproj_px": _PX, "point_reproj_px": _PX, "static_inlier_frac": _FRAC, "static_max_px": _PX,
        "moving_prefix_px": _PX, "point_min_angle_deg": _DEG, "stereo_min_score": (float, -1.0, 1.0),
        "stereo_min_texture": _FRAC,
    },
}


def check_job_config(data: Any, where: str = "config") -> dict[str, dict[str, Any]]:
    """Validate a job's partial config against :data:`JOB_SETTABLE`; returns it unchanged.

    Raises :class:`~traceforge.config.ConfigError` naming the first offending key: a section or key
    that is not settable by a job, a value of the wrong type, or one outside its bounds.
    """
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object of sections, got {type(data).__name__}")
    for section, values in data.items():
        allowed = JOB_SETTABLE.get(section)
        if allowed is None:
            raise ConfigError(f"{where}.{section}: not settable by a job (the server's operator sets it); "
                              f"jobs may set: {', '.join(sorted(JOB_SETTABLE))} (see docs/service.md)")
        if not isinstance(values, dict):
            raise ConfigError(f"{where}.{section}: expected an object, got {type(values).__name__}")
        for key, value in values.items():
            spec = allowed.get(key) if isinstance(key, str) else None
            if spec is None:
                raise ConfigError(f"{where}.{section}.{key}: not settable by a job; in {section!r} a job may set: "
                                  f"{', '.join(sorted(allowed))}")
            problem = _problem(spec, value)
            if problem:
                raise ConfigError(f"{where}.{section}.{key}: {problem}, got {_short(value)}")
    return data


def _problem(spec: Spec, value: Any) -> str | None:
    if spec is bool:
        return None if isinstance(value, bool) else "expected true or false"
    if callable(spec):
        spec = spec()
    if isinstance(spec, tuple) and spec and isinstance(spec[0], str):
        return None if value in spec else f"expected one of {', '.join(spec)}"
    kind, lo, hi = spec
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
        return f"expected {'an integer' if kind is int else 'a number'}"
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"expected a number from {lo} to {hi}"
    return None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# Operator-owned settings that must not reach a job's user through the saved config: endpoints,
# environment-variable names and server file paths. Their values are replaced in what a job publishes.
PRIVATE = {"instructions": ("base_url", "api_key_env"), "learned": ("vggt_weights", "cotracker_weights")}
HIDDEN = "(set by the server)"


def public_config(resolved: dict[str, Any]) -> dict[str, Any]:
    """The resolved config as a job's user may see it: :data:`PRIVATE` values that are set are masked."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in resolved.items()}
    for section, keys in PRIVATE.items():
        for key in keys:
            if out.get(section, {}).get(key) not in (None, ""):
                out[section][key] = HIDDEN
    return out
