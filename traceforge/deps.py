"""Optional dependencies: every check in one place, each with its install hint."""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

# module -> extra that provides it
EXTRAS = {
    "torch": "learned",
    "pycolmap": "colmap",
    "open3d": "viz",
    "mcap": "core",
    "mcap_ros2": "core",
    "av": "core",
    "fastapi": "service",
    "uvicorn": "service",
    "psycopg": "postgres",
    "openai": "vlm",
}

# Packages that are not on PyPI under an installable name: how to get them instead.
SPECIAL = {
    "vggt": "install VGGT from its upstream repository (facebookresearch/vggt) into this environment, "
            "with pip install 'traceforge[learned]'",
    "cotracker": "install CoTracker from its upstream repository (facebookresearch/co-tracker) into this "
                 "environment, with pip install 'traceforge[learned]'",
}


class MissingDependency(ImportError):
    """An optional package a chosen feature needs is not installed."""


def hint(module: str) -> str:
    if module in SPECIAL:
        return SPECIAL[module]
    extra = EXTRAS.get(module)
    if extra in (None, "core"):
        return f"pip install {module}"
    return f"pip install 'traceforge[{extra}]'"


def available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def require(module: str, feature: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependency` saying what needs it and how to get it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingDependency(f"{feature} needs the '{module}' package: {hint(module)}") from e


def import_pycolmap() -> ModuleType:
    """pycolmap, with COLMAP's own (glog) INFO output off where pycolmap honours the setting (3.x;
    pycolmap 4 ignores it, so callers avoid the wrappers that print, see ``camera/_sfm.py``): it
    would flood the progress display. ``traceforge -vv`` (debug logging) keeps it."""
    import logging

    pycolmap = require("pycolmap", "the colmap camera backend")
    if not logging.getLogger("traceforge").isEnabledFor(logging.DEBUG):
        try:
            pycolmap.logging.minloglevel = pycolmap.logging.Level.WARNING.value
        except (AttributeError, TypeError):  # older pycolmap: no glog control; harmless
            pass
    return pycolmap
