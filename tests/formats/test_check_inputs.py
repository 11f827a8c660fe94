"""`seafloor check` on one kind of bad input at a time: each is counted, named (file, and line where there is one),
and fatal only when nothing usable is left."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main

from .conftest import T0, make_nav, write_acfr_dive

IMDIR = "i20240512_031500_cv"
LOG = "dRAWLOGS_cv/combined.RAW.auv"


def _check(dive: Path, capsys, *extra: str) -> tuple[int, str]:
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    rc = main(["check", "--pairs", "0", *extra, str(dive)])
    return rc, capsys.readouterr().out


def _line_of(path: Path, pred) -> int:
    """1-based line number of the first line that pred accepts (counted as the reader counts: splitlines)."""
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if pred(ln))


def _straight_nav(n_s: float = 60.0):
    """make_nav with a constant heading, so that dead reckoning follows the USBL fixes (north at 0.5 m/s)."""
    nav = make_nav(n_s=n_s)
    nav.attitude.heading_rad[:] = 0.0
    nav.dvl.velocity_body_mps[:, 1] = 0.0
    return nav


def test_a_clean_dive_has_no_image_or_navigation_findings(tmp_path, capsys):
    rc, out = _check(write_acfr_dive(tmp_path / "d", nav=_straight_nav()), capsys)
    assert rc == 0 and out.rstrip().endswith("OK")
    assert "navigation plausibility: no impossible depth, depth jump, heading or USBL fix" in out
    assert "image headers: 20 checked, 64x48 px, left uint16 x1, right uint16 x1; usable pairs 10 of 10\n" in out
    assert "skipped labels" not in out


# ------------------------------------------------------------------------------------------------------ images

@pytest.fixture
def dive_and_nav(tmp_path):
    nav = make_nav()
    return write_acfr_dive(tmp_path / "d", nav=nav), nav


def test_zero_byte_image(dive_and_nav, capsys):
    dive, nav = dive_and_nav
    (dive / IMDIR / nav.images.left[2]).write_bytes(b"")
    (dive / IMDIR / nav.images.right[5]).write_bytes(b"")
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert (f"warning: {IMDIR}/{nav.images.left[2]}: zero-byte image: 2 (the file is empty (0 bytes); also "
            f"{IMDIR}/{nav.images.right[5]})") in out
    assert "usable pairs 8 of 10 (zero-byte image 2)" in out


def test_truncated_image(dive_and_nav, capsys):
    import cv2

    dive, nav = dive_and_nav
    p = dive / IMDIR / nav.images.left[3]  # OpenCV's default TIFF: LZW strips; cut through them
    p.write_bytes(p.read_bytes()[:len(p.read_bytes()) * 2 // 3])
    q = dive / IMDIR / nav.images.right[4]  # uncompressed: w x h x 2 bytes of data, and a header at the end
    cv2.imwrite(str(q), np.full((48, 64), 100, np.uint16), [cv2.IMWRITE_TIFF_COMPRESSION, 1])
    q.write_bytes(q.read_bytes()[:64 * 48 * 2 - 100])
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert f"warning: {IMDIR}/{nav.images.left[3]}: truncated image: 2 (" in out
    assert f"also {IMDIR}/{nav.images.right[4]})" in out
    assert "usable pairs 8 of 10 (truncated image 2)" in out
    from pipeline.check_inputs import BadImage, read_image_header

    with pytest.raises(BadImage, match="6144 bytes of image data|TIFF directory") as e:
        read_image_header(q)
    assert e.value.kind == "truncated image"


def test_uncompressed_tiff_whose_strips_hold_too_little_is_truncated(tmp_path):
    """A header that claims fewer bytes than width x height x 2 (a writer cut short) is caught from the header."""
    import struct

    from pipeline.check_inputs import BadImage, read_image_header

    w, h = 680, 512
    tags = [(256, 3, 1, w), (257, 3, 1, h), (258, 3, 1, 16), (259, 3, 1, 1), (273, 4, 1, 8 + 2 + 12 * 7 + 4),
            (277, 3, 1, 1), (279, 4, 1, 1000)]
    ifd = struct.pack("<H", len(tags)) + b"".join(struct.pack("<HHII", *t) for t in tags) + b"\0\0\0\0"
    p = tmp_path / "cut.tif"
    p.write_bytes(b"II*\0" + struct.pack("<I", 8) + ifd + bytes(1000))
    with pytest.raises(BadImage, match=f"needs {w * h * 2} bytes of image data, it holds 1000"):
        read_image_header(p)


def test_wrong_size_image(dive_and_nav, capsys):
    import cv2

    dive, nav = dive_and_nav
    cv2.imwrite(str(dive / IMDIR / nav.images.right[6]), np.zeros((24, 32), np.uint16))
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert (f"warning: {IMDIR}/{nav.images.right[6]}: wrong image size: 1 (32x24 px, the calibration is for "
            "64x48)") in out


def test_unreadable_image(dive_and_nav, capsys):
    dive, nav = dive_and_nav
    (dive / IMDIR / nav.images.left[7]).write_bytes(np.random.default_rng(1).bytes(5000))
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert f"warning: {IMDIR}/{nav.images.left[7]}: unreadable image: 1 (not an image OpenCV can decode" in out


def test_wrong_type_image(dive_and_nav, capsys):
    import cv2

    dive, nav = dive_and_nav
    cv2.imwrite(str(dive / IMDIR / nav.images.left[1]), np.zeros((48, 64), np.uint8))
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert (f"warning: {IMDIR}/{nav.images.left[1]}: wrong image type: 1 (uint8 x1, the other left images are "
            "uint16 x1)") in out


def test_missing_right_image(dive_and_nav, capsys):
    dive, nav = dive_and_nav
    (dive / IMDIR / nav.images.right[8]).unlink()
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert (f"warning: {IMDIR}/{nav.images.left[8]}: missing right image: 1 (its right image "
            f"{nav.images.right[8]} is not on disk)") in out
    assert "usable pairs 9 of 10" in out


def test_no_usable_pair_is_fatal(dive_and_nav, capsys):
    dive, nav = dive_and_nav
    for n in nav.images.left:
        (dive / IMDIR / n).write_bytes(b"")
    rc, out = _check(dive, capsys)
    assert rc == 1
    assert "zero-byte image: 10" in out
    assert f"ERROR: {IMDIR}: no usable image pair: every one of the 10 pairs has a missing or bad image" in out


# ------------------------------------------------------------------------------------------------- calibration

CALIB = "calib/stereo.calib"


def _edit_calib(dive: Path, line: int, text: str) -> None:
    """Replace a line of the 57-number .calib (1 count, then per camera: size, K x3, dist, R x3, t)."""
    p = dive / CALIB
    lines = p.read_text().splitlines()
    lines[line - 1] = text
    p.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("line, text, message", [
    (19, "nan -0.0001 -0.0007", "ERROR: calib/stereo.calib:19: camera 2 (right) translation holds nan (not a finite "
                                "number)"),
    (6, "-0.05 inf 0.0001 -0.0002 0.001", "ERROR: calib/stereo.calib:6: camera 1 (left) distortion holds inf"),
    (3, "-76.8 0 31.7", "ERROR: calib/stereo.calib:3: camera 1 (left) focal length fx = -76.8 px is not positive"),
    (13, "0 0 23.9", "ERROR: calib/stereo.calib:13: camera 2 (right) focal length fy = 0 px is not positive"),
    (16, "1.2 0 0", "ERROR: calib/stereo.calib:16: camera 2 (right) rotation is not a rotation (max |R R^T - I| = "),
    (19, "0 0 0", "ERROR: calib/stereo.calib:19: the stereo baseline is zero (camera 2 translation 0 0 0 m)"),
], ids=["nan", "inf", "focal-negative", "focal-zero", "not-a-rotation", "zero-baseline"])
def test_impossible_calibration_numbers_are_errors_with_their_line(dive_and_nav, capsys, line, text, message):
    dive, _ = dive_and_nav
    _edit_calib(dive, line, text)
    rc, out = _check(dive, capsys)
    assert rc == 1 and message in out, out
    assert out.count("ERROR") == 1


def test_calibration_size_that_does_not_match_the_images(dive_and_nav, capsys):
    dive, _ = dive_and_nav
    _edit_calib(dive, 2, "80 60")
    _edit_calib(dive, 11, "80 60")
    rc, out = _check(dive, capsys)
    assert rc == 1
    assert ("ERROR: calib/stereo.calib:2: the calibration is for 80x60 px images but the images are 64x48 px "
            "(20 of 20)") in out
    assert "wrong image size" not in out  # judged against the images' own size, not once per image


def test_a_readers_error_keeps_its_file_and_line(dive_and_nav, capsys):
    dive, _ = dive_and_nav
    _edit_calib(dive, 4, "0 76.87 abc")
    rc, out = _check(dive, capsys)
    assert rc == 1 and "ERROR: calib/stereo.calib:4: 'abc' is not a number" in out


def test_opencv_yaml_calibration_with_nan_distortion(tmp_path, capsys):
    from core.formats.opencv_yaml import write_opencv_stereo_yaml

    from .conftest import make_calib

    dive = write_acfr_dive(tmp_path / "d")
    (dive / CALIB).unlink()
    p = dive / "calib" / "stereo.yaml"
    write_opencv_stereo_yaml(p, make_calib())
    lines = p.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if "distortion_coefficients" in ln)
    j = next(i for i in range(k, len(lines)) if "data:" in lines[i])
    lines[j] = lines[j].replace("-0.050000000000000003", ".nan")
    p.write_text("\n".join(lines) + "\n")
    rc, out = _check(dive, capsys)
    errors = [ln.strip() for ln in out.splitlines() if ln.strip().startswith("ERROR")]
    assert rc == 1 and len(errors) == 1, out
    # check's own test ("calib/stereo.yaml:13: left distortion holds non-finite values") or the reader's, which
    # may say it first ("calib/stereo.yaml: left.distortion_coefficients: number 1 is nan ... (line 13)")
    assert errors[0].startswith("ERROR: calib/stereo.yaml") and "distortion" in errors[0]
    assert f"stereo.yaml:{k + 1}:" in errors[0] or f"line {k + 1}" in errors[0]


# -------------------------------------------------------------------------------------------------- navigation

def _write_log(dive: Path, nav) -> Path:
    from core.formats.acfr_raw import write_raw_auv

    write_raw_auv(dive / LOG, nav)
    return dive / LOG


def _stamp(t: float) -> str:
    return f"{t:.3f}"


def test_depth_above_the_surface_and_beyond_the_rating(tmp_path, capsys):
    nav = _straight_nav(20.0)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.depth.depth_m[3] = -4.0
    nav.depth.depth_m[30] = 7000.0
    log = _write_log(dive, nav)
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    la = _line_of(log, lambda ln: ln.startswith(f"PAROSCI: {_stamp(nav.depth.stamp_s[3])}"))
    lb = _line_of(log, lambda ln: ln.startswith(f"PAROSCI: {_stamp(nav.depth.stamp_s[30])}"))
    assert f"warning: {log}:{la}: depth above the surface: 1 (-4.00 m (limits.min_depth_m -1))" in out
    assert f"warning: {log}:{lb}: depth beyond the vehicle's rating: 1 (7000.00 m (limits.max_depth_m 6000))" in out


def test_depth_jump(tmp_path, capsys):
    nav = _straight_nav(20.0)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.depth.depth_m[20:] += 30.0  # a step (a pressure sensor glitch), 30 m in 0.5 s
    log = _write_log(dive, nav)
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    line = _line_of(log, lambda ln: ln.startswith(f"PAROSCI: {_stamp(nav.depth.stamp_s[20])}"))
    assert f"warning: {log}:{line}: depth jump: 1 (+30.01 m in 0.50 s (limits.max_vertical_speed_mps 2))" in out
    assert "navigation plausibility: depth jump 1" in out


def test_heading_outside_0_360(tmp_path, capsys):
    nav = _straight_nav(20.0)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    log = dive / LOG
    lines = log.read_text().splitlines()
    idx = [i for i, ln in enumerate(lines) if ln.startswith("PHINS_COMPASS:")]
    for i, h in ((idx[10], "-20"), (idx[50], "400.5")):
        lines[i] = lines[i].replace(" h: 0 ", f" h: {h} ")
    log.write_text("\n".join(lines) + "\n")
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert (f"warning: {log}:{idx[10] + 1}: heading outside [0, 360) deg: 2 (PHINS_COMPASS heading -20; also "
            f"{log}:{idx[50] + 1})") in out


def test_usbl_slant_range_shorter_than_the_depth(tmp_path, capsys):
    nav = _straight_nav(20.0)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.depth.depth_m += 50.0
    nav.usbl.position_ned_m[:, 2] += 50.0
    nav.usbl.slant_range_m[:] = 65.0  # the vehicle at 60 m: plausible
    nav.usbl.slant_range_m[1] = 40.0  # 5 m noise, 4 sigma short: plausible still
    nav.usbl.slant_range_m[2] = 20.0  # cannot reach 60 m down
    log = _write_log(dive, nav)
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    line = _line_of(log, lambda ln: ln.startswith(f"SSBL_FIX: {_stamp(nav.usbl.stamp_s[2])}"))
    assert (f"warning: {log}:{line}: USBL slant range shorter than the depth: 1 (slant range 20.0 m, vehicle depth "
            "60.1 m, noise allowed 21.2 m)") in out


def test_usbl_fix_far_from_dead_reckoning(tmp_path, capsys):
    nav = _straight_nav(60.0)
    dive = write_acfr_dive(tmp_path / "d", nav=nav)
    nav.usbl.position_ned_m[6, :2] += [30.0, -25.0]  # a gross outlier, 39 m off
    log = _write_log(dive, nav)
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    line = _line_of(log, lambda ln: ln.startswith(f"SSBL_FIX: {_stamp(nav.usbl.stamp_s[6])}"))
    import re

    assert re.search(rf"warning: {re.escape(str(log))}:{line}: USBL fix far from dead reckoning: 1 \(3[89]\.\d m from "
                     r"dead reckoning after its drift \(threshold 10\.0 m\)\)", out), out


def test_unused_labels_are_listed_as_skipped_not_warned(tmp_path, capsys):
    dive = write_acfr_dive(tmp_path / "d")
    log = dive / LOG
    log.write_text(log.read_text() + f"OAS:  {T0 + 1:.3f}\trange:12.500 status:0\n"
                                      f"OAS:  {T0 + 2:.3f}\trange:12.400 status:0\n"
                                      f"YSI:  {T0 + 3:.3f}\ttemp:24.512 cond:5.431 sal:35.102\n"
                                      f"@#!:  {T0 + 4:.3f} garbage\n")
    rc, out = _check(dive, capsys)
    assert rc == 0, out
    assert "skipped labels (sensors seafloor does not use): OAS 2, YSI 1\n" in out
    assert "unknown label OAS" not in out and "unknown label YSI" not in out
    garbage = _line_of(log, lambda ln: ln.startswith("@#!"))
    assert f"warning: {log}:{garbage}: " in out  # not a sensor name: still a warning


def test_check_json_and_the_check_stage_carry_the_counts(dive_and_nav, tmp_path, capsys):
    import json

    dive, nav = dive_and_nav
    (dive / IMDIR / nav.images.left[2]).write_bytes(b"")
    assert main(["init", str(dive)]) == 0
    js = tmp_path / "check.json"
    assert main(["check", "--pairs", "0", "--json", str(js), str(dive)]) == 0
    doc = json.loads(js.read_text())
    assert doc["images"]["problems"]["zero-byte image"]["count"] == 1
    assert doc["images"]["usable_pairs"] == 9 and doc["navigation"] == {}
    assert doc["dive_yaml"] == str(dive / "dive.yaml")
