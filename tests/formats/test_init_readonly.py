"""`seafloor init` on read-only dives (`--out`), with an oplab vehicle.yaml, measuring the white level, and on any
bytes at all; and the shared sample dive, which is read-only raw data."""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.cli import main
from core.dive_spec import load_dive_spec
from core.errors import DiveLayoutError, SeafloorError

from .conftest import SHARED_DATA, snapshot, write_acfr_dive


def _make_read_only(root: Path) -> None:
    for p in [root, *root.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def _tree(root: Path) -> dict[str, tuple[int, int, int]]:
    """Names, sizes, mtimes and modes of everything under root (cheap for big image folders)."""
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns, p.stat().st_mode)
            for p in sorted([root, *root.rglob("*")])}


@pytest.fixture
def ro_dive(tmp_path):
    dive = write_acfr_dive(tmp_path / "r20240512_031500_demo")
    _make_read_only(dive)
    yield dive
    for p in [dive, *dive.rglob("*")]:  # let pytest clean up
        p.chmod(p.stat().st_mode | stat.S_IWUSR)


def test_init_on_a_read_only_dive_needs_out_and_writes_nothing_into_it(ro_dive, tmp_path, capsys):
    before = snapshot(ro_dive)
    tree = _tree(ro_dive)
    assert main(["init", str(ro_dive)]) == 1
    err = capsys.readouterr().err
    assert "is read-only (no write permission bits)" in err and "pass --out DIR" in err
    out = tmp_path / "products"
    assert main(["init", str(ro_dive), "--out", str(out)]) == 0
    text = (out / "dive.yaml").read_text()
    assert f"# The dive folder is {ro_dive}." in text and "relative to the dive folder" in text
    spec = load_dive_spec(out / "dive.yaml")
    assert spec.nav.files == ("dRAWLOGS_cv/combined.RAW.auv",)  # relative to the dive, not to out
    capsys.readouterr()
    assert main(["check", "--pairs", "0", str(ro_dive), "--out", str(out)]) == 0
    res = capsys.readouterr().out
    assert f"dive.yaml: {out / 'dive.yaml'}" in res and res.rstrip().endswith("OK")
    assert main(["check", "--pairs", "0", str(ro_dive)]) == 1  # without --out there is no dive.yaml
    assert "seafloor init DIVE --out DIR" in capsys.readouterr().out
    assert snapshot(ro_dive) == before and _tree(ro_dive) == tree


def test_dive_loads_the_spec_from_the_products_folder(ro_dive, tmp_path):
    from pipeline.dive import Dive

    out = tmp_path / "products"
    assert main(["init", str(ro_dive), "--out", str(out)]) == 0
    with pytest.raises(DiveLayoutError, match="is read-only .*pass --out DIR"):
        Dive(ro_dive)  # its products would go into the raw data
    dive = Dive(ro_dive, out)
    assert dive.spec_path == out / "dive.yaml" and dive.spec.images.white_level == 65535.0
    inputs = dive.raw_inputs()
    assert out / "dive.yaml" in [p.resolve() for p in inputs]
    rel = [p.relative_to(dive.root) for p in inputs]  # stage fingerprints name raw inputs this way
    assert Path(os.path.relpath(out / "dive.yaml", ro_dive)) in rel


def test_process_runs_the_check_stage_on_a_read_only_dive(ro_dive, tmp_path):
    out = tmp_path / "products"
    tree = _tree(ro_dive)
    assert main(["init", str(ro_dive), "--out", str(out)]) == 0
    assert main(["process", str(ro_dive), "--out", str(out), "--to", "check", "--workers", "1"]) == 0
    assert "usable pairs 10 of 10" in (out / "check" / "check.txt").read_text()
    assert _tree(ro_dive) == tree


def test_the_products_folders_dive_yaml_wins_over_the_dives(acfr_dive, tmp_path, capsys):
    out = tmp_path / "products"
    assert main(["init", str(acfr_dive)]) == 0
    assert main(["init", str(acfr_dive), "--out", str(out), "--name", "from-out"]) == 0
    assert "the dive has its own dive.yaml" in (out / "dive.yaml").read_text()
    from pipeline.dive import Dive

    assert Dive(acfr_dive, out).spec.name == "from-out"
    assert Dive(acfr_dive).spec.name == acfr_dive.name
    capsys.readouterr()
    assert main(["check", "--pairs", "0", str(acfr_dive), "--out", str(out)]) == 0
    assert f"dive.yaml: {out / 'dive.yaml'}" in capsys.readouterr().out


def test_init_refuses_to_overwrite_the_products_dive_yaml(ro_dive, tmp_path, capsys):
    out = tmp_path / "products"
    assert main(["init", str(ro_dive), "--out", str(out)]) == 0
    assert main(["init", str(ro_dive), "--out", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["init", str(ro_dive), "--out", str(out), "--force"]) == 0


# -------------------------------------------------------------------------------------------------- vehicle.yaml

VEHICLE = """# oplab v1
version: 1
origin: {surge_m: 0.1, sway_m: 0.0, heave_m: 0.0, roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0}
ins: {surge_m: 0.1, sway_m: 0.0, heave_m: -0.2, roll_deg: 0.5, pitch_deg: -1.0, yaw_deg: 2.0}
dvl: {surge_m: -0.4, sway_m: 0.05, heave_m: 0.3, roll_deg: 10.0, pitch_deg: 20.0, yaw_deg: 30.0}
depth: {surge_m: 0.6, sway_m: 0.0, heave_m: 0.1}
camera1: {surge_m: 0.9, sway_m: -0.035, heave_m: 0.4, roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 90.0}
"""


def test_init_reads_vehicle_yaml_beside_the_dive(acfr_dive):
    from core.frames import rot_x, rot_y, rot_z
    from pipeline.dive import Dive

    (acfr_dive.parent / "vehicle.yaml").write_text(VEHICLE)
    assert main(["init", str(acfr_dive)]) == 0
    arms = load_dive_spec(acfr_dive / "dive.yaml").lever_arms
    assert arms.body_T_cam_left == (0.8, -0.035, 0.4, 0.0, 0.0, 90.0)  # relative to the origin entry (0.1 m)
    assert arms.body_T_dvl == (-0.5, 0.05, 0.3, 10.0, 20.0, 30.0)
    assert arms.body_T_attitude == (0.0, 0.0, -0.2, 0.5, -1.0, 2.0)  # ins
    assert arms.body_T_depth == (0.5, 0.0, 0.1, 0.0, 0.0, 0.0)
    assert arms.body_T_usbl == (0.0,) * 6  # not in the file: the default
    text = (acfr_dive / "dive.yaml").read_text()
    assert "# vehicle.yaml camera1" in text and "# default" in text and "no usbl entry" in text
    # oplab's vehicle_R_sensor = Rz(yaw) Ry(pitch) Rx(roll) is what the navigation gets
    R = Dive(acfr_dive).body_T_sensors["dvl"][:3, :3]
    np.testing.assert_allclose(R, rot_z(np.deg2rad(30)) @ rot_y(np.deg2rad(20)) @ rot_x(np.deg2rad(10)), atol=1e-12)


def test_a_bad_vehicle_yaml_is_noted_and_a_named_one_is_an_error(acfr_dive, capsys):
    (acfr_dive / "vehicle.yaml").write_text("camera1: {surge_m: forward}\n")
    assert main(["init", str(acfr_dive)]) == 0
    assert "camera1.surge_m is 'forward', expected a number" in (acfr_dive / "dive.yaml").read_text()
    assert load_dive_spec(acfr_dive / "dive.yaml").lever_arms.body_T_cam_left == (0, 0, 0, 0, 0, 90)
    assert main(["init", "--force", "--vehicle", str(acfr_dive / "vehicle.yaml"), str(acfr_dive)]) == 1
    assert "expected a number" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------- white level

def _write_images(folder: Path, n: int, make) -> list[str]:
    import cv2

    from core.formats.acfr_images import acfr_image_name

    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i in range(n):
        for side in "LR":
            name = acfr_image_name(1715483700.0 + i, side)
            cv2.imwrite(str(folder / name), make(i, side))
            names.append(name)
    return sorted(names)


@pytest.mark.parametrize("dtype, top, white", [(np.uint16, 4000, 4095.0), (np.uint16, 900, 1023.0),
                                               (np.uint16, 60000, 65535.0), (np.uint8, 200, 255.0),
                                               (np.uint16, 16000, 16383.0)])
def test_white_level_is_the_smallest_standard_level_above_the_brightest_value(tmp_path, dtype, top, white):
    from pipeline.inspect_dive import measure_image_levels

    import cv2

    rng = np.random.default_rng(0)
    names = _write_images(tmp_path / "i", 60, lambda i, s: rng.integers(0, top // 2, (24, 32)).astype(dtype))
    img = cv2.imread(str(tmp_path / "i" / names[0]), cv2.IMREAD_UNCHANGED)
    img[0, 0] = top  # one pixel of the first image reaches the top: the sample spreads from the first to the last
    cv2.imwrite(str(tmp_path / "i" / names[0]), img)
    lv = measure_image_levels(tmp_path / "i", names)
    assert lv.white_level == white and lv.max_seen == top and lv.black_level == 0.0
    assert 20 <= lv.n_images <= 40 and lv.n_left == lv.n_right


def test_black_level_only_from_a_common_floor(tmp_path):
    from pipeline.inspect_dive import measure_image_levels

    rng = np.random.default_rng(1)
    names = _write_images(tmp_path / "a", 20, lambda i, s: (64 + np.clip(rng.integers(-500, 3000, (24, 32)), 0, None))
                          .astype(np.uint16))  # dark corners: many pixels sit on the offset
    lv = measure_image_levels(tmp_path / "a", names)
    assert lv.black_level == 64.0 and lv.white_level == 4095.0 and "sensor offset" in lv.black_note
    # darkest pixels anywhere from 30 to 300: scene light, not an offset
    names = _write_images(tmp_path / "b", 20, lambda i, s: (30 + 15 * i + rng.integers(0, 3000, (24, 32)))
                          .astype(np.uint16))
    lv = measure_image_levels(tmp_path / "b", names)
    assert lv.black_level == 0.0 and "left at 0" in lv.black_note


def test_init_writes_the_measured_levels_for_review(tmp_path):
    dive = write_acfr_dive(tmp_path / "d")  # images 0..21497 in uint16 files
    assert main(["init", str(dive)]) == 0
    spec = load_dive_spec(dive / "dive.yaml")
    assert spec.images.white_level == 65535.0 and spec.images.black_level == 0.0
    comments = " ".join(ln.strip()[2:] for ln in (dive / "dive.yaml").read_text().splitlines()
                        if ln.strip().startswith("# "))  # the comments, unwrapped
    assert "REVIEW white_level: measured by init on 20 images (10 left, 10 right)" in comments
    assert "uint16 files, brightest value 21497 -> 65535 (16-bit data)" in comments


def test_simulated_dives_declare_their_white_level(tiny_dive):
    assert load_dive_spec(tiny_dive / "dive.yaml").images.white_level == 65535.0


# --------------------------------------------------------------------------------------------- any bytes at all

_LINES = st.one_of(
    st.binary(max_size=80),
    st.sampled_from([b"RDI: 1715483700.000 alt:2 vx:0.5 vy:0 vz:0 bt_status:0", b"PAROSCI: 1715483700.5 10",
                     b"PHINS_COMPASS: 1715483700.1 r: 0 p: 0 h: 400", b"VIS: 1 [2] PR_x\x00.tif exp: 1",
                     b"GPS_FIX: 1 lat: 95.5 lon: 1.2.3", b"GPS_FIX: 1 lat: -33.8 lon: 151.2", b"\xff\xfe\x00",
                     b"OAS: 1 range:3", b"\r", b"\x85\xe2\x80\xa8", b"SSBL_FIX: nan target_sr: inf", b"\x1b[31m"]))
_NAME = st.binary(min_size=1, max_size=16).map(lambda b: b.replace(b"/", b"_").replace(b"\0", b"_")).filter(
    lambda b: b not in (b".", b".."))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(log=st.lists(_LINES, max_size=30).map(b"\n".join), mission=st.binary(max_size=200),
       vehicle=st.one_of(st.none(), st.binary(max_size=200), st.just(VEHICLE.encode())),
       log_name=_NAME, dive_name=_NAME, image_name=_NAME, csv=st.one_of(st.none(), st.binary(max_size=200)),
       with_origin=st.booleans())
def test_init_writes_valid_yaml_whatever_the_files_hold(log, mission, vehicle, log_name, dive_name, image_name, csv,
                                                        with_origin):
    from pipeline.inspect_dive import check_dive, init_dive

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / os.fsdecode(dive_name)
        (root / "dRAWLOGS_cv").mkdir(parents=True)
        (root / "dRAWLOGS_cv" / (os.fsdecode(log_name) + ".RAW.auv")).write_bytes(log)
        (root / "mission.cfg").write_bytes(mission)
        if vehicle is not None:
            (root / "vehicle.yaml").write_bytes(vehicle)
        imdir = root / "i20240512_031500_cv"
        imdir.mkdir()
        (imdir / "PR_20240512_031500_000_LC16.tif").write_bytes(log[:100])
        (imdir / (os.fsdecode(image_name) + ".png")).write_bytes(mission[:50])
        if csv is not None:
            (root / "images.csv").write_bytes(b"left,right\n" + csv)
        try:
            out, det = init_dive(root, origin=(-33.5, 151.25) if with_origin else None)
        except SeafloorError:
            assert not with_origin  # only a missing origin may stop it
            return
        spec = load_dive_spec(out)  # valid YAML that the schema accepts, whatever the bytes
        assert spec.name == root.name and spec.nav.files[0].endswith(".RAW.auv")
        assert (root / spec.nav.files[0]).is_file()  # the escaped name still names the file
        check_dive(root, n_image_pairs=0)  # and check reports rather than fails


# ---------------------------------------------------------------------------------------------- the shared dive

def test_the_shared_sample_dive_read_only(tmp_path, capsys):
    sample = (SHARED_DATA / "acfr_sample_dive").resolve()
    if not sample.is_dir():
        pytest.skip(f"the shared ACFR sample dive is not at {sample}")
    tree = _tree(sample)
    out = tmp_path / "products"
    assert main(["init", str(sample)]) == 1  # read-only: init says to pass --out
    assert "pass --out DIR" in capsys.readouterr().err
    assert main(["init", str(sample), "--out", str(out)]) == 0
    spec = load_dive_spec(out / "dive.yaml")
    assert spec.lever_arms.body_T_cam_left == (0.8, 0.0, 0.0, 0.0, 0.0, 90.0)  # vehicle.yaml camera1
    assert spec.images.white_level == 4095.0  # 12-bit values in 16-bit TIFFs
    assert spec.nav.files == ("d20071012_055100/20071012_055100.RAW.auv",)
    capsys.readouterr()
    assert main(["check", "--pairs", "1", str(sample), "--out", str(out)]) == 0
    res = capsys.readouterr().out
    assert res.rstrip().endswith("OK")
    assert "skipped labels (sensors seafloor does not use): OAS 1, YSI 1\n" in res
    assert "malformed line (no LABEL: head): 4" in res and "duplicate image (VIS): 1" in res
    assert "image headers: 220 checked, 680x512 px, left uint16 x1, right uint16 x1; usable pairs 110 of 110\n" in res
    assert not (sample / "dive.yaml").exists() and not (sample / "products").exists()
    assert _tree(sample) == tree
