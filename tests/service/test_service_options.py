"""Job options become the sidecar the pipeline reads (same schema as a user's sidecar file)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from traceforge.service.options import JobOptions
from traceforge.io.errors import InputError
from traceforge.io.sidecar import parse_sidecar


def test_depth_camera_and_intrinsics_reach_the_sidecar(tmp_path):
    T = [[1, 0, 0, -0.025], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    opts = JobOptions.model_validate({
        "intrinsics": {"fx": 525, "fy": 525, "cx": 320, "cy": 240},
        "depth_camera": {"K": [[585, 0, 320], [0, 585, 240], [0, 0, 1]], "color_from_depth": T},
        "segments": [{"frames": [0, 30]}],
    })
    path = tmp_path / "rec.json"
    path.write_text(json.dumps(opts.sidecar()))
    sc = parse_sidecar(path)
    assert np.allclose(sc.K, [[525, 0, 320], [0, 525, 240], [0, 0, 1]])
    assert np.allclose(sc.depth_K[0], [585, 0, 320]) and np.allclose(sc.color_from_depth, T)
    assert sc.segments == [{"frames": [0, 30], "instruction": None}]


def test_docs_list_exactly_the_keys_a_job_may_set():
    """docs/service.md's allow-list table matches :data:`traceforge.job_config.JOB_SETTABLE`."""
    import re
    from pathlib import Path

    from traceforge.job_config import JOB_SETTABLE

    doc = (Path(__file__).resolve().parents[2] / "docs" / "service.md").read_text()
    table = {}
    for m in re.finditer(r"^\| `(\w+)` \| (`.*)\|$", doc, re.M):
        if m.group(1) in JOB_SETTABLE:
            table[m.group(1)] = re.findall(r"`(\w+)`(?: \(`|,|$| )", m.group(2) + " ")
    assert {s: sorted(k) for s, k in table.items()} == {s: sorted(k) for s, k in JOB_SETTABLE.items()}


def test_every_settable_key_is_a_real_config_field():
    import dataclasses

    from traceforge.config import Config
    from traceforge.job_config import JOB_SETTABLE

    cfg = Config()
    for section, keys in JOB_SETTABLE.items():
        names = {f.name for f in dataclasses.fields(getattr(cfg, section))}
        assert set(keys) <= names, (section, set(keys) - names)


@pytest.mark.parametrize("intrinsics, key", [
    ({"fx": "525", "fy": 525, "cx": 320, "cy": 240}, "fx"),   # a string is not a number, in both
    ({"fx": 525, "fy": True, "cx": 320, "cy": 240}, "fy"),    # nor a boolean
    ({"fx": 525, "fy": 525, "cx": 320}, "cy"),
    ({"K": [[0, 0, 320], [0, 525, 240], [0, 0, 1]]}, "K"),
    ({"fx": 525, "fy": 525, "cx": 320, "cy": 240, "dist": [0.1, 0.2, 0.3]}, "dist"),
])
def test_options_and_sidecar_files_follow_one_rule(tmp_path, intrinsics, key):
    """The API's ``intrinsics`` and a user's sidecar file are checked by the same model
    (:class:`traceforge.schema.SidecarFile`): what one refuses, the other refuses, naming the same key."""
    with pytest.raises(ValidationError) as api:
        JobOptions.model_validate({"intrinsics": intrinsics})
    assert key in str(api.value)
    path = tmp_path / "rec.json"
    path.write_text(json.dumps(intrinsics))
    with pytest.raises(InputError, match=rf"rec\.json: sidecar field '{key}' "):
        parse_sidecar(path)


@pytest.mark.parametrize("fps", [1e-300, 0.05, 1000.5, 1e9, True, "30"])
def test_fps_bounds_are_the_same_for_options_and_sidecars(tmp_path, fps):
    """A frame rate outside 0.1-1000 (or not a number) is refused by both: a tiny one used to pass, then
    overflow the GIF preview's frame duration and be retried as a transient error."""
    with pytest.raises(ValidationError, match="fps"):
        JobOptions.model_validate({"fps": fps})
    path = tmp_path / "rec.json"
    path.write_text(json.dumps({"fps": fps}))
    with pytest.raises(InputError, match=r"rec\.json: sidecar field 'fps' "):
        parse_sidecar(path)
    for ok in (0.1, 29.97, 1000):
        path.write_text(json.dumps({"fps": ok}))
        assert parse_sidecar(path).fps == ok == JobOptions.model_validate({"fps": ok}).fps
