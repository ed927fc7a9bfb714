"""The storage contract's job options in code: what ``POST /v1/jobs`` accepts in ``options``.

Light on purpose (pydantic and the standard library only, no numpy or cv2), so the API process
validates with the same models the project documents (docs/service.md). Intrinsics, a separate depth
camera, segments and the video-level instruction become the sidecar JSON written beside the upload
(which :mod:`traceforge.io.sidecar` reads); their rules are the sidecar models' in :mod:`traceforge.schema`; ``pose``, ``tracker``, the MCAP topics and ``config`` (a
partial pipeline config, checked against :data:`traceforge.job_config.JOB_SETTABLE`) choose how the
worker runs.
"""

from __future__ import annotations

from typing import Any

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, field_validator, model_validator

from .schema import Fps, Matrix3, Matrix4, Segment, check_depth_camera, IntrinsicsFields

_NAME = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Intrinsics(IntrinsicsFields, _Strict):
    """Pinhole intrinsics: ``K`` (3x3) or ``fx, fy, cx, cy``; optional OpenCV ``dist`` (the sidecar's rules)."""

    @model_validator(mode="after")
    def _given(self) -> "Intrinsics":
        if self.K is not None and any(v is not None for v in (self.fx, self.fy, self.cx, self.cy)):
            raise ValueError("give either K or fx, fy, cx, cy, not both")
        if self.K_matrix() is None:
            raise ValueError("intrinsics need K, or all of fx, fy, cx, cy")
        return self


class DepthCamera(_Strict):
    """A depth stream from its own camera (the sidecar's ``depth_K`` and ``color_from_depth``)."""

    K: Matrix3 = Field(description="the depth camera's 3x3 intrinsics")
    color_from_depth: Matrix4 = Field(description="4x4 rigid transform, metres: p_color = color_from_depth @ p_depth")

    @model_validator(mode="after")
    def _check(self) -> "DepthCamera":
        check_depth_camera(self.K, self.color_from_depth, ("K", "color_from_depth"))
        return self


class JobOptions(_Strict):
    """How to process one upload. Every field is optional."""

    pose: str | None = Field(None, pattern=_NAME, description="camera backend (default: auto)")
    tracker: str | None = Field(None, pattern=_NAME, description="tracker backend (default: auto)")
    intrinsics: Intrinsics | None = None
    depth_camera: DepthCamera | None = None
    fps: Fps | None = Field(None, description="frame rate override, 0.1 to 1000 (a number, not a string)")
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
