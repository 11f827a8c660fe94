"""The pipeline core: config layers, dive.yaml schema, atomic writes, the light CLI."""

import subprocess
import sys
from pathlib import Path

import pytest

from core.atomic import atomic_open, atomic_path
from core.dataclass_yaml import parse_set
from pipeline.config import RunConfig, config_class, load_config
from core.dataclass_yaml import field_docs
from core.dive_spec import load_dive_spec
from core.errors import ConfigError, DiveLayoutError

HEAVY = ["open3d", "gtsam", "cv2", "pymeshlab", "rasterio", "matplotlib", "dask", "scipy", "trimesh"]


def test_cli_help_is_light():
    code = ("import sys, time; t = time.perf_counter(); from pipeline.cli import build_parser; "
            "build_parser().format_help(); "
            f"heavy = [m for m in {HEAVY!r} if m in sys.modules]; print(heavy, time.perf_counter() - t)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    heavy, seconds = out.rsplit("]", 1)
    assert heavy.strip() == "[", f"seafloor --help imported heavy modules: {heavy}]"
    assert float(seconds) < 1.0


def test_cli_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "--help"], capture_output=True, text=True).stdout
    for cmd in ("demo", "process", "stages"):
        assert cmd in out


def test_cli_reports_user_errors_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "process", str(tmp_path / "nope"), "--workers", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "no such dive folder" in r.stderr


def test_every_config_field_has_a_docstring():
    import dataclasses

    import typing

    def walk(cls):
        docs = field_docs(cls)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"
            if isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name])

    sections = typing.get_type_hints(config_class())
    assert "run" in sections
    for cls in sections.values():
        walk(cls)


def test_config_layers(tmp_path):
    (tmp_path / "config.yaml").write_text("run:\n  workers: 3\n")
    cfg = load_config("default", tmp_path)
    assert cfg.run.workers == 3
    cfg = load_config("default", tmp_path, ["run.workers=5", "run.scheduler=tcp://127.0.0.1:8786"])
    assert cfg.run.workers == 5 and cfg.run.scheduler == "tcp://127.0.0.1:8786"
    assert load_config("default").run == RunConfig()


def test_config_unknown_key_suggests(tmp_path):
    with pytest.raises(ConfigError, match="did you mean workers"):
        load_config("default", None, ["run.worker=2"])
    (tmp_path / "config.yaml").write_text("run:\n  schedular: x\n")
    with pytest.raises(ConfigError, match=r"config.yaml: run.schedular: unknown key; did you mean scheduler"):
        load_config("default", tmp_path)
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config("default", None, ["run.workers=two"])
    with pytest.raises(ConfigError, match="preset 'nope' not found"):
        load_config("nope")


def test_parse_set_nests_and_types():
    assert parse_set(["a.b.c=1", "a.d=true", "e=x"]) == {"a": {"b": {"c": 1}, "d": True}, "e": "x"}
    with pytest.raises(ConfigError, match="expected section.key=value"):
        parse_set(["novalue"])


def test_dive_spec_unknown_key_names_the_line(tmp_path):
    p = tmp_path / "dive.yaml"
    p.write_text("origin: {latitude_deg: -33.8, longitude_deg: 151.2}\nname: x\nlever_arm:\n  body_T_dvl: [0,0,0,0,0,0]\n")
    with pytest.raises(DiveLayoutError, match=r"dive.yaml:3: lever_arm: unknown key; did you mean lever_arms"):
        load_dive_spec(p)
    p.write_text("name: x\n")
    with pytest.raises(DiveLayoutError, match="missing key 'origin'"):
        load_dive_spec(p)
    with pytest.raises(DiveLayoutError, match="no dive.yaml"):
        load_dive_spec(tmp_path / "missing" / "dive.yaml")
    p.write_text("origin: {latitude_deg: -33.8, longitude_deg: 151.2}\nlever_arms:\n  body_T_dvl: [0, 0]\n")
    with pytest.raises(DiveLayoutError, match="expected 6 values"):
        load_dive_spec(p)


def test_atomic_write_keeps_old_content_on_error(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(p) as f:
            f.write("half")
            raise RuntimeError("crash")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]
    with atomic_path(tmp_path / "b.npz") as tmp:
        assert tmp.suffix == ".npz"
        tmp.write_bytes(b"x")
    assert (tmp_path / "b.npz").read_bytes() == b"x"
    assert (tmp_path / "b.npz").stat().st_mode & 0o044 == 0o044  # readable by others, like any written file


def test_local_frame_round_trip():
    import numpy as np

    from core.geo import LocalFrame

    f = LocalFrame(-33.84, 151.26)
    n, e = f.to_north_east(np.array([-33.84, -33.839]), np.array([151.26, 151.261]))
    assert abs(n[0]) < 1e-6 and abs(e[0]) < 1e-6
    assert 110 < n[1] < 112 and 91 < e[1] < 94  # 0.001 deg of latitude ~ 111 m, of longitude ~ 92.5 m here
    lat, lon = f.to_lat_lon(n, e)
    assert np.allclose(lat, [-33.84, -33.839], atol=1e-10) and np.allclose(lon, [151.26, 151.261], atol=1e-10)
    assert f.utm_epsg() == 32756


def test_every_preset_loads():
    from pipeline.config import preset_names

    names = preset_names()
    assert {"default", "fast"} <= set(names)
    for name in names:
        load_config(name)
