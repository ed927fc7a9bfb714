"""Configuration: plain dataclasses, one docstring per field, saved with every output.

Load a partial config from JSON or TOML with :func:`load_config`; unknown keys are an error so a typo
never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .backend_config import ColmapConfig, LearnedConfig
from .checks import ConfigError, _check_choice, check_value

VERSION = "0.1.0"


@dataclass
class ChunkConfig:
    """How a video is cut into chunks when no segments are given."""

    method: str = field(default="events", metadata={"choices": "chunkers"})
    """Chunker without given segments (one of the registered chunkers, :data:`traceforge.registry.CHUNKERS`):
    "events" cuts where something moves on its own (camera motion
    alone does not count; see ``events`` and :mod:`traceforge.chunking.events`); "fixed" cuts windows of
    ``window`` frames every ``stride`` frames. Segments given in a sidecar always win."""
    window: int = 48
    """Fixed-window length in frames."""
    stride: int = 0
    """Frames between fixed-window starts; 0 means the window length (no overlap)."""
    min_frames: int = 8
    """Chunks shorter than this many frames are not written (a trailing remainder, a tiny segment)."""
    query_stride: int = 5
    """Frames between a chunk's query (reference) frames: one triplet per query frame ``s, s+stride, ...``
    (the reference runs start a fresh grid every 5 frames); 0 means one triplet per chunk, from its start."""
    query_min_frames: int = 8
    """A query frame ``f`` after the chunk's start makes a triplet only while ``end - f`` is at least this
    many frames (the chunk's first frame always makes one)."""
    horizon: int = 128
    """Frames each query frame's grid is tracked for, at most (the reference traces 128 frames into
    the future): a triplet's trace spans ``[f, min(end, f + horizon))``, and a long chunk costs in
    proportion to its length, not its square (:mod:`traceforge.tracking.schedule`); 0: to the chunk's end."""
    context_frames: int = 16
    """Frames after a chunk's end decoded with it and given to camera backends that look beyond the
    chunk (colmap: more parallax for a chunk in which the camera moves little); 0: the chunk alone."""


@dataclass
class EventConfig:
    """Event chunking (``chunk.method = "events"``): where something moves that the camera's own motion
    does not explain. Pixels are at the working resolution (long side ``work_size``); times in seconds are
    rounded to whole frames at the input's frame rate. See :mod:`traceforge.chunking.events`."""

    work_size: int = 320
    """Long side, pixels, of the grey frames the motion pass works on (never upscaled)."""
    step_s: float = 0.033
    """Time between the two frames compared (at least one frame): pixel thresholds are per this step."""
    pair_fps: float = 0.0
    """Frame pairs measured per second of video, about: above it only every ``round(fps / pair_fps)``-th
    frame's pair is measured (still ``step_s`` apart, so the thresholds keep their meaning) and the
    frames between take the smaller value of the pairs around them; 0 measures every frame. Off by
    default: 15 on a 30 fps clip measures half the pairs, half the flow work (03_blocks.mp4's chunks
    move by a frame), but a signal that flickers around
    the thresholds is sampled differently (redkitchen_tum's three events [1, 25), [60, 74),
    [135, 143) become two, [1, 24), [59, 74))."""
    grid_step: int = 8
    """Spacing, pixels, of the grid of points whose flow is measured."""
    fb_max_px: float = 0.5
    """Forward-backward flow disagreement above which a point is dropped, pixels."""
    min_eig: float = 0.001
    """Lucas-Kanade minimum-eigenvalue threshold: points on flat texture are dropped."""
    still_diff: int = 6
    """A pixel whose grey level changes by at most this between the two frames counts as unchanged..."""
    still_reach_px: int = 32
    """... and a point with no changed pixel within this many pixels (a box) is tracked on the finest
    pyramid level only, as nothing there moved (the same chunks on the four shared real clips;
    a fifth less CPU a pair with a camera at rest: 03_blocks.mp4 16.7 -> 13.5 ms, none with a moving
    one); 0 tracks every point on every level."""
    min_points: int = 30
    """A frame pair with fewer tracked points than this measures nothing (motion 0)."""
    ransac_px: float = 1.0
    """RANSAC inlier threshold of the camera-motion homography and fundamental matrix, pixels."""
    residual_px: float = 0.5
    """A point moves on its own when its flow misses the camera homography by more than this, pixels..."""
    epipolar_px: float = 1.0
    """... and it misses the epipolar geometry by more than this, pixels, ..."""
    parallax_ratio: float = 1.5
    """... or its homography miss is above this times the median flow (larger than parallax can be)."""
    smooth_s: float = 0.1
    """Width of the running median that smooths the per-frame moving fraction."""
    high: float = 0.015
    """Hysteresis: an event needs a (smoothed) fraction of moving points at least this somewhere..."""
    low: float = 0.006
    """... and lasts while the fraction stays at or above this."""
    min_event_s: float = 0.2
    """Active stretches shorter than this (after merging) are noise and dropped."""
    merge_gap_s: float = 0.3
    """Events separated by a still gap shorter than this become one."""
    pad_s: float = 0.04
    """Still context added before and after each event (never past the middle of a gap to the next)."""
    min_chunk_s: float = 0.5
    """Shorter events are widened (centred) to this length, and to at least ``chunk.min_frames``."""
    max_chunk_s: float = 6.0
    """Longer activity is split at its quietest moments into chunks of at most this length (and at
    least half of it)..."""
    split_overlap_s: float = 0.5
    """... that overlap by this much."""


@dataclass
class InstructionConfig:
    """Language instructions from a vision-language model behind an OpenAI-compatible chat-completions
    API (vLLM, Ollama, llama.cpp server, hosted APIs). See :mod:`traceforge.instructions`."""

    base_url: str | None = None
    """API base URL, e.g. "http://host:8000/v1"; None reads TRACEFORGE_VLM_BASE_URL; "" turns it off."""
    model: str | None = None
    """Model name sent with each request; None reads TRACEFORGE_VLM_MODEL."""
    api_key_env: str = "TRACEFORGE_VLM_API_KEY"
    """Environment variable holding the API key (sent as a bearer token); the key itself is never put
    in a config, because the config is saved in every manifest."""
    timeout_s: float = 60.0
    """Timeout of one request, seconds."""
    max_retries: int = 4
    """Retries of a request after a timeout, a connection error, 408, 409, 429 or a 5xx answer, by the
    openai SDK: it waits 0.5 s doubling (at most 8 s), or what a Retry-After header says."""
    invalid_retries: int = 1
    """Times an answer that is not valid (bad JSON, missing key, over the word limit) is asked again."""
    breaker_failures: int = 3
    """After this many chunks in a row that could not reach the model, later chunks skip it..."""
    breaker_cooldown_s: float = 120.0
    """... for this long, seconds."""
    response_format: Literal["json_schema", "json_object", "none"] = "json_schema"
    """"json_schema" (strict schema), "json_object" (any JSON; older servers) or "none"."""
    temperature: float = 0.2
    """Sampling temperature."""
    max_tokens: int = 300
    """Answer length limit, tokens."""
    image_max_side: int = 768
    """The frames are shrunk to this long side before sending (never enlarged); 0 sends them as is."""
    jpeg_quality: int = 90
    """JPEG quality of the frames sent."""
    human_hint: bool = True
    """Show the model the chunk's human instruction (if any) as a hint."""


@dataclass
class TrackConfig:
    """Point tracking."""

    grid: int = 20
    """Keypoint grid side: grid x grid points in the reference frame."""
    aux_points: int = 400
    """Corner features the sensor backend detects at each pose keyframe (not written)."""
    aux_min_distance: int = 8
    """Minimum spacing of the extra features, pixels."""
    lk_window: int = 15
    """Lucas-Kanade window side of the grid tracks, pixels."""
    lk_levels: int = 3
    """Lucas-Kanade pyramid levels above full resolution."""
    fb_max_px: float = 1.0
    """Forward-backward error above which a point counts as lost, pixels."""
    ref_refine: bool = True
    """Re-align each tracked point against its reference-frame patch so drift does not accumulate."""
    ref_max_shift_px: float = 2.0
    """A reference re-alignment that moves a point further than this is rejected, pixels."""
    max_patch_error: float = 20.0
    """Mean absolute patch difference (0-255) against the reference above which a point is occluded."""
    step_px: float = 0.0
    """Skip a frame while the image's motion from the last tracked frame through the next one stays
    within this many working pixels (the 99th percentile of a coarse flow's length); the frames
    between take the straight line between their tracked neighbours
    (:mod:`traceforge.tracking.schedule`); 0: every frame. Off by default: at 12 the default pipeline
    is 1.3x faster on 03_blocks.mp4 and 1.7x on pstudio.mp4 and fr1_rpy's figures hold, but the
    synthetic hard scene's re-found share falls from 0.90 to 0.72 and a plain box face slid before a
    camera at rest ends 55 px off (4.4 px); below 3 it keeps every figure and saves nothing."""
    max_step: int = 5
    """... and the step from one tracked frame to the next within this many frames."""
    max_fps: float = 0.0
    """Instead of ``step_px``: track a chunk at most this many frames a second, whatever moves (every
    k-th frame plus the query frames); 0: off. Off by default: at 15 fps fr1_rpy's fast turns lose
    delta_avg 0.718 -> 0.676, at 10 fps 0.559."""
    # The "flowlk" tracker (the CPU default; see traceforge.tracking.flowlk).
    work_size: int = 640
    """flowlk: long side, pixels, of the working resolution (larger inputs are tracked shrunk; positions
    are reported in source pixels; never upscaled)."""
    flow_scale: float = 0.5
    """flowlk: the dense flow is computed at this fraction of the working resolution."""
    flow_preset: Literal["ultrafast", "fast", "medium"] = "fast"
    """flowlk: OpenCV DIS preset of the dense flow: "ultrafast", "fast" or "medium"."""
    half_window: int = 7
    """flowlk: half side, pixels, of the reference patch aligned and scored (window 2 h + 1)."""
    search_px: int = 4
    """flowlk: how far, working pixels, the alignment may move a point from its flow prediction."""
    refind_px: int = 8
    """flowlk: ... and from its motion-model prediction (re-finding after occlusion or a miss)."""
    refind_wide_px: int = 32
    """flowlk: radius, working pixels, of the exhaustive search that re-finds a textured point neither
    prediction pinned (a long occlusion leaves the prediction far off); 0 turns it off."""
    refind_wide_frames: int = 12
    """flowlk: ... only for points hidden at most this many frames (at most 256 points a frame, the most
    recently hidden first): a point gone longer is left to its prediction and the narrow re-find."""
    refind_margin: float = 0.1
    """flowlk: the wide search's best correlation must beat the best one elsewhere by this much
    (repeated texture is ambiguous, not a re-find)."""
    jacobian_px: float = 4.0
    """flowlk: spacing, working pixels, of the flow samples that give a patch's local affine change."""
    min_texture: float = 4.0
    """flowlk: smaller structure-tensor eigenvalue (grey levels^2 per pixel) a reference patch needs to
    be aligned by its own texture; below it the point is carried (motion model, else the flow)."""
    ncc_pin: float = 0.75
    """flowlk: correlation with the warped reference above which the aligned position wins."""
    ncc_occluded: float = 0.4
    """flowlk: a textured point matching its reference below this, sharp and blurred, is occluded."""
    ncc_centre_back: float = 0.85
    """flowlk: a hidden textured point whose centre window (7x7) matches its reference at least this
    well at its model position is visible again, though its whole window does not match (a nearby
    edge covers part of it); it counts as carried (``carried_conf``). 1.01 turns this off."""
    ncc_side_back: float = 0.95
    """flowlk: the same for one half of its window (top, bottom, left or right, with the centre line):
    an edge that covers the other half, however near the point, leaves this half to match. Below
    0.95 points on the synthetic scene came back 5-15 px off; 1.01 turns this off."""
    anchor_inliers: int = 30
    """flowlk: a grid whose static layer (layer 0) pinned too few points to be fitted in a frame (fast
    motion, blur) takes its map from ORB features of its reference frame matched to the frame, when
    at least this many matches agree on a homography; 0 turns it off."""
    flat_mean_change: float = 60.0
    """flowlk: a texture-poor patch whose mean grey level moved by more than this is covered."""
    flat_sd_rise: float = 30.0
    """flowlk: ... or whose grey-level spread rose by more than this (texture it never had)."""
    carried_conf: float = 0.3
    """flowlk: ``conf`` of a visible point carried by flow or neighbours rather than its own texture."""
    pinned_conf: float = 0.5
    """flowlk: points at or above this ``conf`` (pinned by their own texture) anchor the motion model."""
    model_neighbours: int = 8
    """flowlk: nearest pinned points whose residuals from the homography place a point that did not pin,
    and whose positions give each point's affine map (the mesh)."""
    model_ridge: float = 0.1
    """flowlk: pull of the mesh's affine fits towards a pure translation (few or collinear neighbours)."""
    model_outlier_px: float = 3.0
    """flowlk: RANSAC threshold of the motion model's homography and residual scale of the mesh's
    affine fits, working pixels."""
    share_px: float = 1.0
    """flowlk: a later query grid's point within this many working pixels of a point of an earlier
    grid, seen in its frame on the static layer and held there by its own texture or an exact map,
    takes that point's track (offset through its affine map) instead of being tracked again
    (:mod:`traceforge.tracking._share`: with a camera at rest every background point of a later
    grid); 0 tracks every grid by itself."""
    still_grey: float = 1.0
    """flowlk: a point whose flow is below ``still_flow_px`` and whose blurred patch differs from the
    one of the frame it was last measured in by less than this (grey levels, centre-weighted mean;
    nowhere by more than 6x this) keeps its place, visibility and confidence without being
    measured again (:mod:`traceforge.tracking._still`: a camera at rest; a point not pinned by its
    own texture only on an exact static layer); 0 measures every point in every frame."""
    still_flow_px: float = 0.1
    """flowlk: ... and the largest flow, working pixels, at which it may be held."""
    model_reach_px: float = 20.0
    """flowlk: softening distance, working pixels, of the inverse-square weights that spread pinned
    points' residuals from the homography to their neighbours."""


@dataclass
class CameraConfig:
    """Depth and camera pose estimation and its quality gates."""

    depth_min: float = 0.1
    """Depth below this (metres) is treated as unknown."""
    depth_max: float = 20.0
    """Depth above this (metres) is treated as unknown."""
    depth_edge_tol: float = 0.05
    """Relative depth spread of the 4 neighbours above which sampling takes the nearest pixel."""
    depth_continuity_tol: float = 0.03
    """A trace point's depth reading more than this (relative) away from where its last lifted position
    says it should be is a jump, not trusted for up to 2 frames (a track a pixel off near a depth edge
    reads the surface behind it); 0 turns the check off."""
    depth_continuity_px: int = 2
    """... a jumping point takes the depth within this many pixels that continues it, where depth is
    read at the track (backends without their own per-point depth); 0: the frame gets no depth."""
    ransac_px: float = 2.0
    """PnP RANSAC inlier threshold, pixels."""
    min_inliers: int = 20
    """A frame whose PnP has fewer inliers has no reliable pose."""
    max_reproj_px: float = 2.0
    """A frame whose median inlier reprojection error is above this has no reliable pose, pixels."""
    pose_lk_window: int = 21
    """Lucas-Kanade window of the pose features (at their reduced resolution), pixels."""
    pose_downscale: int = 1
    """Pose features are tracked at 1/2^k resolution (0 = full resolution)."""
    keyframe_every: int = 8
    """Frames between pose keyframes (fresh corners are detected at each)."""
    keyframe_min_tracked: int = 80
    """A new keyframe starts early when fewer PnP inliers than this remain."""
    min_good_frames: float = 0.9
    """Fraction of a chunk's frames that need a reliable pose for the chunk to be 3D."""
    min_depth_fill: float = 0.3
    """Fraction of grid points with valid depth in the reference frame needed for 3D."""
    depth_fallback_mm: float = 6.0
    """A frame PnP cannot register (blur, fast turns) is registered by depth-only ICP against the
    previous frame when that leaves at most this median point-to-plane residual, millimetres (0 = off)."""
    depth_edge_margin_px: int = 3
    """The sensor backend gives no depth to a trace point within this many pixels of a depth edge or
    hole (the point stays 2D in that frame): colour and depth are registered only to a few pixels,
    so depth read there may be the other surface's. 0 = off."""
    rolling_shutter_s: float = 0.0
    """Rolling-shutter readout time of the colour camera, first row to last, seconds (0 = global
    shutter). When set, the sensor backend rotates each observation to its frame's middle-row pose
    with the angular velocity of its own first pass, and the lift does the same."""
    depth_rolling_shutter_s: float = 0.0
    """Rolling-shutter readout time of the depth camera, seconds (0 = global shutter): depth row v
    is taken as seen at its own time when colour rays are looked up in it."""
    depth_timing: bool = True
    """Read depth at the depth image's own time stamp when it differs from the colour's (TUM): the
    sensor backend maps each colour ray through the camera motion between the two, interpolated
    from its own first-pass poses."""
    max_rotation_disagreement_deg: float = 0.25
    """RGB-only cameras (colmap): over a chunk's frame steps, the 90th percentile of the degrees by which
    the camera's rotation disagrees with the image motion (the better of a rotation-only homography,
    allowed the angle the step subtends at the scene, and an essential matrix) may be at most this, else
    the chunk is 2D. Measured (docs/colmap.md): -0.17-0.12 on apple.mp4 and 7-Scenes redkitchen's right
    chunks, 0.32-0.76 on wrong fr1_rpy chunks."""
    max_depth_vs_points: float = 0.06
    """RGB-only cameras (colmap): the largest median relative difference between a query frame's dense
    depth and the triangulated points it sees; beyond it that frame's triplet is 2D. Measured: 1.6-4.6 %
    on redkitchen, 6.6-32 % on fr1_rpy's wrong depth maps (23-71 % AbsRel against the sensor)."""


@dataclass
class RetimeConfig:
    """Arc-length retiming of the per-frame traces to a fixed number of steps."""

    mode: Literal["spread", "interval"] = "spread"
    """"spread": steps span the whole chunk at equal arc length; "interval": the public reference
    code's convention (fixed arc-length interval in (u/W, v/H, Z), first ``steps`` samples)."""
    steps: int = 32
    """Number of steps of every trace."""
    top_frac: float = 0.05
    """Fraction of points that move most that define the shared time warp."""
    interval: float = 0.05
    """Arc-length interval of the "interval" mode."""


@dataclass
class OutputConfig:
    """What is written besides the storage contract's required files."""

    jpeg_quality: int = 95
    """JPEG quality of the reference frame."""
    previews: bool = False
    """Write per-chunk previews: track overlay (mp4, GIF) and a picture of the 3D trace."""


@dataclass
class Config:
    """Everything that decides an output; saved in each manifest."""

    pose: str = "auto"
    """Depth/pose backend: "auto" or a registered name (see ``traceforge backends``)."""
    tracker: str = "auto"
    """Tracker: "auto" or a registered name."""
    chunk: ChunkConfig = field(default_factory=ChunkConfig)
    """Chunking."""
    events: EventConfig = field(default_factory=EventConfig)
    """Event chunking (``chunk.method = "events"``)."""
    instructions: InstructionConfig = field(default_factory=InstructionConfig)
    """Language instructions."""
    track: TrackConfig = field(default_factory=TrackConfig)
    """Tracking."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Depth and pose."""
    retime: RetimeConfig = field(default_factory=RetimeConfig)
    """Retiming."""
    output: OutputConfig = field(default_factory=OutputConfig)
    """Output files."""
    colmap: ColmapConfig = field(default_factory=ColmapConfig)
    """The "colmap" (RGB-only structure from motion) backend."""
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    """Learned backends (VGGT, CoTracker3): weights paths and devices; TRACEFORGE_* variables override."""
    color_topic: str | None = None
    """MCAP colour topic override."""
    depth_topic: str | None = None
    """MCAP depth topic override."""


def to_dict(cfg: Config) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def from_dict(data: dict[str, Any], cls: type = Config, where: str = "config") -> Any:
    """Build ``cls`` from a (partial) nested dict, rejecting unknown keys, values of the wrong type
    (a bool for a number, a string for a number...) and values outside a field's choices, each with
    the key's full path."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table/object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = from_dict(value, hint, f"{where}.{name}")
        else:
            kwargs[name] = check_value(hint, value, f"{where}.{name}")
            if fields[name].metadata.get("choices") == "chunkers":
                _check_choice(value, _chunker_names(), f"{where}.{name}")
    return cls(**kwargs)


def _chunker_names() -> tuple[str, ...]:
    from .registry import chunker_names  # registered at run time: a new chunker is one module

    return chunker_names()


def read_config_dict(path: Path | None) -> dict[str, Any]:
    """The raw (partial) settings of a JSON or TOML config file; {} for None."""
    if path is None:
        return {}
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config ({e.strerror})") from e
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {e}") from e
    return data


def parse_overrides(items: list[str] | tuple[str, ...] | None) -> dict[str, Any]:
    """``["section.key=value", ...]`` (``--set``) as a partial config dict. A value is read as JSON when
    it parses (``3``, ``0.5``, ``true``, ``null``, ``"text"``), else taken as a plain string."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, eq, raw = item.partition("=")
        parts = key.strip().split(".")
        if not eq or not all(parts):
            raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. chunk.window=32")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item!r}: {part} is set both as a value and as a section")
        node[parts[-1]] = value
    return out


def deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """``b`` over ``a``, section by section (neither is changed)."""
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: Path | None, overrides: list[str] | tuple[str, ...] | None = None) -> Config:
    """Read a JSON or TOML config file (any subset of the fields), then ``--set`` overrides on top;
    None and no overrides give the defaults. Every value is checked (:func:`from_dict`)."""
    raw = deep_merge(read_config_dict(path), parse_overrides(overrides))
    return from_dict(raw, Config, str(path) if path else "config")
