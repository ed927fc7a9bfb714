"""The configuration is typed and checked when it is loaded: a bad type, a bad choice or an unknown key
is an error naming the key's full path; ``--set`` reaches every field; every field has a docstring."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import subprocess
import sys

import pytest

from traceforge.config import Config, ConfigError, from_dict, load_config, parse_overrides, to_dict


@pytest.mark.parametrize("data,message", [
    ({"chunk": {"window": True}}, "config.chunk.window: expected an integer, got True"),
    ({"chunk": {"window": "48"}}, "config.chunk.window: expected an integer, got '48'"),
    ({"camera": {"ransac_px": "2"}}, "config.camera.ransac_px: expected a finite number, got '2'"),
    ({"track": {"ref_refine": 1}}, "config.track.ref_refine: expected true or false, got 1"),
    ({"chunk": {"method": "scenes"}}, "config.chunk.method: expected one of 'events', 'fixed', got 'scenes'"),
    ({"retime": {"mode": "uniform"}}, "config.retime.mode: expected one of 'spread', 'interval'"),
    ({"instructions": {"base_url": 8000}}, "config.instructions.base_url: expected a string, got 8000"),
    ({"learned": {"dtype": "fp8"}}, "config.learned.dtype: expected one of"),
    ({"chunk": {"windw": 3}}, "config.chunk: unknown key(s) windw; known: method"),
    ({"tracks": {}}, "config: unknown key(s) tracks"),
    ({"chunk": 3}, "config.chunk: expected a table/object, got int"),
])
def test_bad_values_name_their_key(data, message):
    with pytest.raises(ConfigError) as e:
        from_dict(data)
    assert message in str(e.value)


def test_good_values_load_and_ints_become_floats():
    cfg = from_dict({"camera": {"ransac_px": 3}, "instructions": {"base_url": None}, "color_topic": "/c"})
    assert cfg.camera.ransac_px == 3.0 and isinstance(cfg.camera.ransac_px, float)
    assert cfg.instructions.base_url is None and cfg.color_topic == "/c"
    assert from_dict(to_dict(Config())) == Config()  # what every manifest saves loads back


def test_overrides_parse_and_merge_over_the_file(tmp_path):
    assert parse_overrides(["chunk.window=32", "track.ref_refine=false", "instructions.model=qwen2.5-vl",
                            "instructions.base_url=null"]) == {
        "chunk": {"window": 32}, "track": {"ref_refine": False},
        "instructions": {"model": "qwen2.5-vl", "base_url": None}}
    f = tmp_path / "c.toml"
    f.write_text('[chunk]\nmethod = "fixed"\nwindow = 16\n')
    cfg = load_config(f, ["chunk.window=24"])
    assert cfg.chunk.method == "fixed" and cfg.chunk.window == 24
    for bad in ("chunk", "=3", "chunk..window=3"):
        with pytest.raises(ConfigError, match="expected section.key=value"):
            parse_overrides([bad])
    with pytest.raises(ConfigError, match="config.chunk.window: expected an integer"):
        load_config(None, ["chunk.window=1.5"])


def test_cli_set_reaches_the_saved_config(tmp_path):
    r = subprocess.run([sys.executable, "-m", "traceforge.cli", "config", "--set", "events.high=0.02",
                        "--set", "output.previews=true"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["events"]["high"] == 0.02 and got["output"]["previews"] is True
    r = subprocess.run([sys.executable, "-m", "traceforge.cli", "config", "--set", "events.hihg=0.02"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown key(s) hihg" in r.stderr and "Traceback" not in r.stderr


def _sections(cls=Config):
    yield cls
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(f.default_factory if f.default_factory is not dataclasses.MISSING else None):
            yield from _sections(f.default_factory)


def test_every_field_has_one_docstring():
    for cls in _sections():
        body = ast.parse(inspect.getsource(cls)).body[0].body
        documented = [n.target.id for i, n in enumerate(body) if isinstance(n, ast.AnnAssign) and i + 1 < len(body)
                      and isinstance(body[i + 1], ast.Expr) and isinstance(body[i + 1].value, ast.Constant)]
        assert documented == [f.name for f in dataclasses.fields(cls)], cls.__name__


@pytest.mark.parametrize("argv,env,needle", [
    (["traceforge.cli", "worker", "--data", "d"], {"TRACEFORGE_LEASE_S": "abc"},
     "environment variable TRACEFORGE_LEASE_S='abc': expected a number"),
    (["traceforge.service.cli", "serve", "--data", "d"], {"TRACEFORGE_WORKER_NICE": "1.5"},
     "environment variable TRACEFORGE_WORKER_NICE='1.5': expected an integer"),
    (["traceforge.workers", "--data", "d"], {"TRACEFORGE_POLL_S": "inf"}, "TRACEFORGE_POLL_S='inf': expected a finite number"),
    (["traceforge.service.cli", "serve", "--data", "d"], {"TRACEFORGE_UPLOAD_IDLE_S": "abc"},
     "environment variable TRACEFORGE_UPLOAD_IDLE_S='abc': expected a number"),
])
def test_one_environment_parser_everywhere(tmp_path, argv, env, needle):
    """The library, the workers and the API read TRACEFORGE_* the same way: one line, exit 2."""
    import os

    e = {k: v for k, v in os.environ.items() if not k.startswith("TRACEFORGE_")}
    e.update(env)
    r = subprocess.run([sys.executable, "-m", *argv], cwd=tmp_path, env=e, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_learned_settings_from_the_environment_are_checked():
    from traceforge.learned import LearnedConfig

    with pytest.raises(ConfigError, match="environment variable TRACEFORGE_DTYPE: expected one of"):
        LearnedConfig.from_env({"TRACEFORGE_DTYPE": "fp8"})
    with pytest.raises(ConfigError, match="TRACEFORGE_WINDOW='x': expected an integer"):
        LearnedConfig.from_env({"TRACEFORGE_WINDOW": "x"})
    assert LearnedConfig.from_env({"TRACEFORGE_DTYPE": "bf16", "TRACEFORGE_WINDOW": " 24 "}).window == 24
