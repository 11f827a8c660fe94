"""Fuzzing every reader: any input gives a SeafloorError naming the file (or a counted warning), never a crash.

Two strategies per reader: random bytes (NUL, non-UTF-8, CR, very long lines), and mutations of a valid file written
by the project's own writers (delete / duplicate / truncate / swap lines, replace a token with garbage, NaN, inf,
huge numbers or nothing, insert binary). The mutations find far more than random bytes do.

Profiles: `ci` (default) is derandomized, so a run is reproducible and CI cannot flake; `dev`
(SEAFLOOR_HYPOTHESIS_PROFILE=dev) explores new random examples and more of them.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import SeafloorError

settings.register_profile("ci", derandomize=True, database=None, deadline=None, max_examples=100,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("dev", deadline=None, max_examples=600, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = settings.get_profile(os.environ.get("SEAFLOOR_HYPOTHESIS_PROFILE", "ci"))
FEW = settings(PROFILE, max_examples=max(20, PROFILE.max_examples // 4))  # random bytes: cheap, rarely useful


# ------------------------------------------------------------------------------------------------- strategies

GARBAGE = [b"", b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e309", b"-1e309", b"1e300", b"-1e300",
           b"1e-320", b"0", b"-0", b"-1", b"2", b"3", b"0.5", b"9" * 400, b"abc", b"\x00", b"\xff\xfe\xfd",
           b"\xc3\x28", b"\r", b"[", b"]", b"{", b"}", b":", b"::", b"-", b".", b"1.2.3", b"0x10", b"1_000",
           b"True", b"null", b"~", b"'", b'"', b"#", b"%", b",", b"- ", b"&a", b"*a", b"!!binary", b"\t",
           b"-32.768", b"1e5", b"[1, 2]", b"{a: 1}", b"%YAML:1.0", b"!!opencv-matrix", b"\xef\xbb\xbf",
           b"\x1b[2J", b"\\", "\u00e9".encode("utf-8"), "\u2028".encode(), b"key:",
           b"ORIGIN_LATITUDE", b"VERSION 9", b"stamp_s", b"RDI:", b"x" * 5000]
TOKEN_SPLIT = re.compile(rb"([\s,\[\]{}:]+)")

_blob = st.one_of(st.sampled_from(GARBAGE), st.binary(max_size=48))
_mutation = st.tuples(st.sampled_from(["delete", "duplicate", "truncate", "token", "insert", "swap", "long",
                                       "newline"]),
                      st.integers(0, 1 << 20), st.integers(0, 1 << 20), _blob)
# Half the examples change a single token: most crashes hide behind one bad number in an otherwise valid file.
_token = st.tuples(st.just("token"), st.integers(0, 1 << 20), st.integers(0, 1 << 20), _blob)
MUTATIONS = st.one_of(st.lists(_token, min_size=1, max_size=1), st.lists(_mutation, min_size=1, max_size=5))


def mutate(data: bytes, muts) -> bytes:
    """Apply mutations to the lines of `data`; the indexes wrap, so any drawn integers fit."""
    lines = data.split(b"\n")
    for kind, i, j, blob in muts:
        if not lines:
            lines = [b""]
        i %= len(lines)
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "truncate":
            lines[i] = lines[i][: j % (len(lines[i]) + 1)]
        elif kind == "token":
            parts = TOKEN_SPLIT.split(lines[i])
            words = [k for k, p in enumerate(parts) if p and not TOKEN_SPLIT.fullmatch(p)]
            if words:
                parts[words[j % len(words)]] = blob
                lines[i] = b"".join(parts)
            else:
                lines[i] = blob
        elif kind == "insert":
            lines.insert(i, blob)
        elif kind == "swap":
            k = j % len(lines)
            lines[i], lines[k] = lines[k], lines[i]
        elif kind == "long":
            lines[i] = (lines[i] or b"x") * (1 + 100_000 // (len(lines[i]) + 1))
        elif kind == "newline":
            return b"\r\n".join(lines) if j % 2 else b"\r".join(lines)
    return b"\n".join(lines)


RANDOM_BYTES = st.one_of(
    st.binary(max_size=3000),
    st.lists(_blob, max_size=40).map(lambda parts: b"\n".join(parts)),
    st.lists(st.sampled_from(GARBAGE), max_size=60).map(lambda parts: b" ".join(parts)))


def expect_clean(fn, path: Path, *args, **kwargs):
    """Call a reader: a result, or a SeafloorError naming the file. Anything else fails the test."""
    try:
        return fn(path, *args, **kwargs)
    except SeafloorError as e:
        assert path.name in str(e), f"error does not name the file {path.name}: {e}"
        return None


# ------------------------------------------------------------------------------------------------- valid files

@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict[str, bytes]:
    """Valid files written by the project's writers (small, so each example is quick)."""
    from core.trajectory import write_tum
    from core.formats.acfr_calib import write_acfr_calib
    from core.formats.acfr_pose import write_stereo_pose_est, write_vehicle_pose_est
    from core.formats.acfr_raw import write_raw_auv
    from core.formats.native import write_native_nav
    from core.formats.opencv_yaml import write_opencv_stereo_yaml
    from core.geo import LocalFrame

    from .conftest import make_calib, make_nav

    d = tmp_path_factory.mktemp("valid")
    nav = make_nav(n_s=3.0, n_pairs=3)
    # Every label once or more: 3DM too, which make_nav's PHINS attitude does not write.
    write_raw_auv(d / "a.RAW.auv", nav)
    out = {"raw": (d / "a.RAW.auv").read_bytes() + b"3DM: 1715483700.050 Roll: 1.5 Pitch: -0.2 Heading: 351.0\n"}
    calib = make_calib((1360, 1024))
    for v in (55, 57, 100):
        write_acfr_calib(d / f"{v}.calib", calib, variant=v)
        out[f"calib{v}"] = (d / f"{v}.calib").read_bytes()
    for layout in ("oplab", "opencv"):
        write_opencv_stereo_yaml(d / f"{layout}.yaml", calib, layout=layout)
        out[f"yaml_{layout}"] = (d / f"{layout}.yaml").read_bytes()
    import yaml
    m = lambda a: {"rows": int(np.shape(a)[0]), "cols": int(np.shape(a)[1]),  # noqa: E731
                   "data": np.ravel(a).tolist()}
    out["yaml_plain"] = yaml.safe_dump(
        {"left": {"image_width": 1360, "image_height": 1024, "camera_matrix": m(calib.K_left),
                  "distortion_coefficients": calib.dist_left.tolist()},
         "right": {"image_width": 1360, "image_height": 1024, "camera_matrix": calib.K_right.tolist(),
                   "distortion_coefficients": m(calib.dist_right.reshape(1, 5))},
         "extrinsics": {"rotation_matrix": m(calib.right_R_left),
                        "translation_vector": calib.right_t_left_m.tolist()}}).encode()
    from core.frames import make_pose, rpy_to_matrix
    from core.trajectory import Trajectory

    T = np.stack([make_pose(rpy_to_matrix(0.1 * i, -0.05, 0.3 * i), [i, -2.0 * i, 20 + i]) for i in range(4)])
    traj = Trajectory(1715483700.0 + np.arange(4) * 0.5, T, ids=np.arange(4) + 7)
    frame = LocalFrame(-33.84, 151.26)
    names = [f"PR_20240512_031500_{i:03d}" for i in range(4)]
    for v in (1, 2):
        write_stereo_pose_est(d / f"s{v}.data", traj, [n + "_LC16.tif" for n in names],
                              [n + "_RC16.tif" for n in names], np.array([2.0, 0, 1.5, 2.5]), frame, version=v)
        out[f"stereo{v}"] = (d / f"s{v}.data").read_bytes()
    write_vehicle_pose_est(d / "v.data", traj, np.array([2.0, 0, 1.5, 2.5]), frame)
    out["vehicle"] = (d / "v.data").read_bytes()
    write_tum(d / "t.tum", traj)
    out["tum"] = (d / "t.tum").read_bytes()
    write_native_nav(d / "nav", nav)
    for p in sorted((d / "nav").iterdir()):
        out[f"native/{p.name}"] = p.read_bytes()
    out["dive_yaml"] = (
        b"version: 1\nname: r20240512_031500_demo\nvehicle: sirius\n"
        b"origin: {latitude_deg: -33.8400, longitude_deg: 151.2600}\n"
        b"nav: {format: acfr_raw, files: [dRAWLOGS_cv/combined.RAW.auv], attitude_source: auto}\n"
        b"images: {format: acfr, folder: i20240512_031500_cv, bayer: RGGB, max_pair_dt_s: 0.01}\n"
        b"calibration: {format: acfr_calib, file: calib/stereo.calib}\n"
        b"time_offsets_s: {dvl: 0.0, depth: 0.0, attitude: 0.0, usbl: 0.0, images: 0.0}\n"
        b"lever_arms:\n  body_T_dvl: [0.0, 0.0, 0.3, 0, 0, 0]\n  body_T_cam_left: [0.5, -0.035, 0.4, 0, 0, 90]\n"
        b"truth: null\nnotes: ''\n")
    out["config_yaml"] = (b"run:\n  workers: 2\n  scheduler: ''\nnav:\n  dvl_rate_hz: 5.0\n"
                          b"stereo:\n  loops:\n    max_iterations: 2\n  bundle:\n    enabled: false\n"
                          b"mesh:\n  voxel_size_m: 0.02\n")
    return out


@pytest.fixture(scope="module")
def work() -> Path:
    d = Path(tempfile.mkdtemp(prefix="fuzz-"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _write(work: Path, name: str, data: bytes) -> Path:
    p = work / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


# ------------------------------------------------------------------------------------------------- the readers

def _raw(path):
    from core.formats.acfr_raw import read_raw_auv

    nav, report = read_raw_auv(path, _raw_options())
    # Whatever survives must be usable: finite stamps, sorted.
    for s in (nav.dvl.stamp_s, nav.depth.stamp_s, nav.attitude.stamp_s):
        assert np.all(np.isfinite(s)) and np.all(np.diff(s) > 0)
    return nav


def _raw_options():
    from core.formats.acfr_raw import RawReadOptions
    from core.geo import LocalFrame

    return RawReadOptions(local_frame=LocalFrame(-33.84, 151.26))


def _calib(path):
    from core.formats.acfr_calib import read_acfr_calib

    return _check_calib(read_acfr_calib(path))


def _yaml(path):
    from core.formats.opencv_yaml import read_opencv_stereo_yaml

    return _check_calib(read_opencv_stereo_yaml(path, image_size=(1360, 1024)))


def _intrinsics(path):
    from core.formats.opencv_yaml import read_opencv_intrinsics

    return read_opencv_intrinsics(path)


def _check_calib(c):
    """A calibration that parsed must be one the stereo code can use."""
    for a in (c.K_left, c.K_right, c.dist_left, c.dist_right, c.right_R_left, c.right_t_left_m):
        assert np.all(np.isfinite(a))
    assert c.K_left[0, 0] > 0 and c.K_right[1, 1] > 0 and c.baseline_m > 0
    assert min(c.image_size) > 0
    return c


def _stereo(path):
    from core.formats.acfr_pose import read_stereo_pose_est

    return read_stereo_pose_est(path)


def _vehicle(path):
    from core.formats.acfr_pose import read_vehicle_pose_est

    return read_vehicle_pose_est(path)


def _tum(path):
    from core.trajectory import read_tum

    t = read_tum(path)
    assert np.all(np.isfinite(t.world_T_x))
    return t


def _dive_spec(path):
    from core.dive_spec import load_dive_spec

    return load_dive_spec(path)


def _config(path):
    from pipeline.config import load_config

    return load_config(None, path.parent)


READERS = {  # valid-file key -> (file name, reader)
    "raw": ("a.RAW.auv", _raw),
    "calib55": ("c55.calib", _calib), "calib57": ("c57.calib", _calib), "calib100": ("c100.calib", _calib),
    "yaml_oplab": ("oplab.yaml", _yaml), "yaml_opencv": ("opencv.yaml", _yaml), "yaml_plain": ("plain.yaml", _yaml),
    "stereo1": ("s1.data", _stereo), "stereo2": ("s2.data", _stereo), "vehicle": ("v.data", _vehicle),
    "tum": ("t.tum", _tum),
    "dive_yaml": ("dive.yaml", _dive_spec),
    "config_yaml": ("config.yaml", _config),
}


def test_valid_files_parse(valid, work):
    """The fuzzing starts from files every reader accepts."""
    for key, (name, reader) in READERS.items():
        assert reader(_write(work / key, name, valid[key])) is not None, key
    assert _native(valid, work, "dvl.csv", valid["native/dvl.csv"]) is not None


@pytest.mark.parametrize("key", list(READERS))
@settings(PROFILE)
@given(muts=MUTATIONS)
def test_mutated_file_fails_cleanly(valid, work, key, muts):
    name, reader = READERS[key]
    expect_clean(reader, _write(work / key, name, mutate(valid[key], muts)))


@pytest.mark.parametrize("key", ["raw", "calib57", "yaml_oplab", "stereo2", "vehicle", "tum", "dive_yaml",
                                 "config_yaml"])
@FEW
@given(data=RANDOM_BYTES)
def test_random_bytes_fail_cleanly(work, key, data):
    name, reader = READERS[key]
    expect_clean(reader, _write(work / key, name, data))


@settings(PROFILE, max_examples=max(20, PROFILE.max_examples // 3))
@given(muts=MUTATIONS)
def test_mutated_opencv_intrinsics_fail_cleanly(valid, work, muts):
    expect_clean(_intrinsics, _write(work / "intr", "intrinsics.yml", mutate(valid["yaml_opencv"], muts)))


def _native(valid, work: Path, which: str, data: bytes):
    from core.formats.native import read_native_nav

    folder = work / "native" / "nav"
    folder.mkdir(parents=True, exist_ok=True)
    for k, v in valid.items():
        if k.startswith("native/"):
            (folder / k.split("/", 1)[1]).write_bytes(v)
    path = folder / which
    path.write_bytes(data)
    try:
        nav, _ = read_native_nav(folder, _raw_options())
    except SeafloorError as e:
        assert which in str(e), f"error does not name {which}: {e}"
        return None
    for s in (nav.dvl.stamp_s, nav.depth.stamp_s, nav.attitude.stamp_s):
        assert np.all(np.isfinite(s)) and np.all(np.diff(s) > 0)
    return nav


@pytest.mark.parametrize("which", ["dvl.csv", "depth.csv", "attitude.csv", "usbl.csv", "gps.csv", "images.csv"])
@settings(PROFILE, max_examples=max(20, PROFILE.max_examples // 2))
@given(muts=MUTATIONS)
def test_mutated_native_fails_cleanly(valid, work, which, muts):
    _native(valid, work, which, mutate(valid[f"native/{which}"], muts))


@FEW
@given(data=RANDOM_BYTES)
def test_random_native_fails_cleanly(valid, work, data):
    _native(valid, work, "dvl.csv", data)


_SET_ITEM = st.one_of(
    st.text(max_size=40),
    st.builds(lambda k, v: f"{k}={v}",
              st.sampled_from(["run.workers", "run.scheduler", "run", "nav.dvl_rate_hz", "stereo.loops",
                               "stereo.loops.max_iterations", "mesh.voxel_size_m", "mesh", "a.b.c", ".", "..",
                               "run..workers", "", " run.workers ", "run.workers.x", "nav.estimate_heading_bias"]),
              st.one_of(st.sampled_from([g.decode("utf-8", "replace") for g in GARBAGE]), st.text(max_size=20))))


@settings(PROFILE)
@given(items=st.lists(_SET_ITEM, max_size=4))
def test_config_set_overrides_fail_cleanly(items):
    from pipeline.config import load_config

    try:
        load_config(None, None, items)
    except SeafloorError as e:
        assert "--set" in str(e) or "expected section.key=value" in str(e), str(e)
