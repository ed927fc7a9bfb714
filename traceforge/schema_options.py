"""The storage contract's job options in code: what ``POST /v1/jobs`` accepts in ``options``.

Light on purpose (pydantic and the standard library only, no numpy or cv2), so the API process
validates with the same models the project documents (docs/service.md). Intrinsics, a separate depth
camera, segments and the video-level instruction become the sidecar JSON written beside the upload
(which :mod:`traceforge.io.sidecar` reads); ``pose``, ``tracker``, the MCAP topics and ``config`` (a
partial pipeline config, checked against :data:`traceforge.job_config.JOB_SETTABLE`) choose how the
worker runs.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, field_validator, model_validator

_NAME = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Intrinsics(_Strict):
    """Pinhole intrinsics: ``K`` (3x3) or ``fx, fy, cx, cy``; optional OpenCV ``dist``."""

    K: list[list[float]] | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    dist: list[float] | None = None

    @model_validator(mode="after")
    def _check(self) -> "Intrinsics":
        four = [self.fx, self.fy, self.cx, self.cy]
        if self.K is not None:
            if any(v is not None for v in four):
                raise ValueError("give either K or fx, fy, cx, cy, not both")
            if len(self.K) != 3 or any(len(r) != 3 for r in self.K):
                raise ValueError("K must be a 3x3 matrix")
            fx, fy = self.K[0][0], self.K[1][1]
        elif all(v is not None for v in four):
            fx, fy = self.fx, self.fy
        else:
            raise ValueError("intrinsics need K, or all of fx, fy, cx, cy")
        values = [x for r in self.K for x in r] if self.K is not None else four
        if not all(math.isfinite(v) for v in values):  # type: ignore[arg-type]
            raise ValueError("intrinsics must be finite numbers")
        if not (fx > 0 and fy > 0):  # type: ignore[operator]
            raise ValueError("focal lengths must be positive")
        if self.dist is not None and len(self.dist) not in (4, 5, 8, 12, 14):
            raise ValueError("dist must have 4, 5, 8, 12 or 14 coefficients (OpenCV order)")
        if self.dist is not None and not all(math.isfinite(v) for v in self.dist):
            raise ValueError("dist coefficients must be finite numbers")
        return self


class DepthCamera(_Strict):
    """A depth stream from its own camera (the sidecar's ``depth_K`` and ``color_from_depth``)."""

    K: list[list[float]] = Field(description="the depth camera's 3x3 intrinsics")
    color_from_depth: list[list[float]] = Field(
        description="4x4 rigid transform, metres: p_color = color_from_depth @ p_depth")

    @model_validator(mode="after")
    def _check(self) -> "DepthCamera":
        K, T = self.K, self.color_from_depth
        if len(K) != 3 or any(len(r) != 3 for r in K) or not all(math.isfinite(x) for r in K for x in r):
            raise ValueError("depth_camera.K must be a 3x3 matrix of finite numbers")
        if not (K[0][0] > 0 and K[1][1] > 0):
            raise ValueError("depth_camera.K needs positive focal lengths")
        if len(T) != 4 or any(len(r) != 4 for r in T) or not all(math.isfinite(x) for r in T for x in r):
            raise ValueError("depth_camera.color_from_depth must be a 4x4 matrix of finite numbers")
        R = [r[:3] for r in T[:3]]
        # numpy stays out of the API process: R R^T = I checked by hand
        ortho = all(abs(sum(R[i][k] * R[j][k] for k in range(3)) - (i == j)) < 1e-3
                    for i in range(3) for j in range(3))
        if not ortho or any(abs(a - b) > 1e-9 for a, b in zip(T[3], (0, 0, 0, 1))):
            raise ValueError("depth_camera.color_from_depth must be rigid: a rotation, a translation in metres, "
                             "last row 0 0 0 1")
        return self


class Segment(_Strict):
    """One chunk given by the user: half-open ``frames`` [start, end) or ``seconds`` [a, b]."""

    frames: list[int] | None = Field(None, min_length=2, max_length=2)
    seconds: list[float] | None = Field(None, min_length=2, max_length=2)
    instruction: str | None = Field(None, max_length=10_000)

    @model_validator(mode="after")
    def _check(self) -> "Segment":
        if (self.frames is None) == (self.seconds is None):
            raise ValueError("a segment needs exactly one of 'frames' or 'seconds'")
        a, b = self.frames if self.frames is not None else self.seconds  # type: ignore[misc]
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise ValueError("a segment's range must be [start, end] with 0 <= start < end")
        return self


class JobOptions(_Strict):
    """How to process one upload. Every field is optional."""

    pose: str | None = Field(None, pattern=_NAME, description="depth/pose backend (default: auto)")
    tracker: str | None = Field(None, pattern=_NAME, description="tracker backend (default: auto)")
    intrinsics: Intrinsics | None = None
    depth_camera: DepthCamera | None = None
    fps: float | None = Field(None, gt=0, le=10_000, description="frame rate override")
    segments: list[Segment] | None = Field(None, max_length=100_000)
    instruction: str | None = Field(None, max_length=10_000, description="video-level instruction text",
                                    validation_alias=AliasChoices("instruction", "instructions"))
    color_topic: str | None = Field(None, max_length=512)
    depth_topic: str | None = Field(None, max_length=512)
    config: dict[str, Any] | None = Field(
        None, description="pipeline settings a job may choose (chunking, thresholds, retiming, previews); "
                          "only the keys listed in docs/service.md, anything else is refused")

    @field_validator("config")
    @classmethod
    def _check_config(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        if v is not None:
            from traceforge.config import ConfigError
            from traceforge.job_config import check_job_config

            try:
                check_job_config(v)
            except ConfigError as e:
                raise ValueError(str(e)) from e
        return v

    def sidecar(self) -> dict[str, Any] | None:
        """The sidecar JSON for these options, or None when they say nothing about the recording."""
        sc: dict[str, Any] = {}
        if self.intrinsics is not None:
            sc.update(self.intrinsics.model_dump(exclude_none=True))
        if self.depth_camera is not None:
            sc["depth_K"] = self.depth_camera.K
            sc["color_from_depth"] = self.depth_camera.color_from_depth
        if self.fps is not None:
            sc["fps"] = self.fps
        if self.instruction is not None:
            sc["instruction"] = self.instruction
        if self.segments:
            sc["segments"] = [s.model_dump(exclude_none=True) for s in self.segments]
        return sc or None

    def canonical(self) -> dict[str, Any]:
        """A normal form (for storage and the idempotency check)."""
        return self.model_dump(exclude_none=True, mode="json")
