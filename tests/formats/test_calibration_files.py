"""ACFR .calib (55/57/100) and OpenCV FileStorage YAML: round trips, identical rectification, loud bad input."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import CalibrationError
from core.formats.acfr_calib import read_acfr_calib, rectify, write_acfr_calib
from core.formats.opencv_yaml import read_opencv_intrinsics, read_opencv_stereo_yaml, write_opencv_stereo_yaml

from .conftest import SHARED_DATA, make_calib


def _same_calib(a, b, atol=1e-12):
    for k in ("K_left", "dist_left", "K_right", "dist_right", "right_R_left", "right_t_left_m"):
        assert np.allclose(getattr(a, k), getattr(b, k), atol=atol, rtol=0), k
    assert a.image_size == b.image_size


@pytest.mark.parametrize("variant", [55, 57, 100])
def test_calib_round_trip_each_variant(tmp_path, variant):
    calib = make_calib((1360, 1024))
    if variant == 55:
        calib.dist_left[4] = calib.dist_right[4] = 0.0
    p = tmp_path / "stereo.calib"
    write_acfr_calib(p, calib, variant=variant)
    assert len(p.read_text().split()) == variant
    _same_calib(read_acfr_calib(p), calib)


def test_calib_100_holds_opencv_rectification(tmp_path):
    calib = make_calib((1360, 1024))
    p = tmp_path / "stereo.calib"
    write_acfr_calib(p, calib, variant=100)
    v = np.array(p.read_text().split(), dtype=float)
    R1, R2, P1, P2, Q = rectify(calib)
    assert np.allclose(v[57:66].reshape(3, 3), R1) and np.allclose(v[66:75].reshape(3, 3), R2)
    assert np.allclose(v[75:84].reshape(3, 3), P1[:, :3]) and np.allclose(v[84:100].reshape(4, 4), Q)


def _calib_numbers(calib, variant=57) -> list[float]:
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        write_acfr_calib(Path(d) / "c.calib", calib, variant)
        return [float(x) for x in (Path(d) / "c.calib").read_text().split()]


def _write_numbers(path, v) -> None:
    path.write_text(" ".join(repr(float(x)) for x in v) + "\n")


def test_calib_wrong_number_count_is_an_error(tmp_path):
    v = _calib_numbers(make_calib())
    _write_numbers(tmp_path / "a.calib", v[:-1])
    with pytest.raises(CalibrationError, match=r"a.calib: has 56 numbers, expected 55 \(no k3\), 57 \(k3\) or 100"):
        read_acfr_calib(tmp_path / "a.calib")
    _write_numbers(tmp_path / "b.calib", v + [0.0] * 32)
    with pytest.raises(CalibrationError, match="89 numbers is the old 'stefs calib' variant"):
        read_acfr_calib(tmp_path / "b.calib")


def test_calib_impossible_matrices_are_errors(tmp_path):
    v = _calib_numbers(make_calib())
    # per camera: w h K(9) dist(5) R(9) t(3) = 28 numbers after the leading camera count
    bad_r = list(v)
    bad_r[1 + 28 + 2 + 9 + 5] = 1.2  # right camera R[0,0]
    _write_numbers(tmp_path / "r.calib", bad_r)
    with pytest.raises(CalibrationError, match=r"r.calib: camera 2 \(right\): rotation is not orthonormal"):
        read_acfr_calib(tmp_path / "r.calib")
    mirror = list(v)
    mirror[1 + 2 + 9 + 5 + 8] = -1.0  # left R = diag(1, 1, -1): orthonormal but det -1
    _write_numbers(tmp_path / "m.calib", mirror)
    with pytest.raises(CalibrationError, match="camera 1 \\(left\\): rotation .* det = -1"):
        read_acfr_calib(tmp_path / "m.calib")
    bad_k = list(v)
    bad_k[1 + 2 + 8] = 2.0  # left K[2,2]
    _write_numbers(tmp_path / "k.calib", bad_k)
    with pytest.raises(CalibrationError, match=r"camera 1 \(left\): camera matrix .* is not \[fx 0 cx; 0 fy cy; 0 0 1\]"):
        read_acfr_calib(tmp_path / "k.calib")
    three = list(v)
    three[0] = 3
    _write_numbers(tmp_path / "n.calib", three)
    with pytest.raises(CalibrationError, match="camera count, expected 2, got 3"):
        read_acfr_calib(tmp_path / "n.calib")


def test_calib_comment_or_missing_file_is_an_error(tmp_path):
    p = tmp_path / "c.calib"
    p.write_text("// stefs calib\n2 1360 1024\n")
    with pytest.raises(CalibrationError, match=r"c.calib:1: '//' is not a number"):
        read_acfr_calib(p)
    with pytest.raises(CalibrationError, match="no such calibration file"):
        read_acfr_calib(tmp_path / "none.calib")


def test_calib_with_non_identity_left_camera_composes_the_extrinsics(tmp_path):
    from core.frames import rpy_to_matrix

    calib = make_calib((640, 480))
    common_R_left = rpy_to_matrix(0.1, -0.2, 0.3)
    left_T = np.eye(4)
    left_T[:3, :3], left_T[:3, 3] = common_R_left.T, [0.2, -0.1, 0.05]  # left_T_common
    right_T = calib.right_T_left @ left_T
    v = _calib_numbers(calib)
    v[1 + 2 + 9 + 5: 1 + 2 + 9 + 5 + 12] = [*left_T[:3, :3].ravel(), *left_T[:3, 3]]
    o = 1 + 28 + 2 + 9 + 5
    v[o: o + 12] = [*right_T[:3, :3].ravel(), *right_T[:3, 3]]
    _write_numbers(tmp_path / "c.calib", v)
    _same_calib(read_acfr_calib(tmp_path / "c.calib"), calib, atol=1e-12)


@pytest.mark.parametrize("layout", ["oplab", "opencv"])
def test_calib_to_yaml_gives_identical_rectification(tmp_path, layout):
    """The chain .calib -> StereoCalibration -> YAML -> StereoCalibration -> .calib keeps stereoRectify exact."""
    import cv2

    calib = make_calib((1360, 1024))
    write_acfr_calib(tmp_path / "a.calib", calib, 57)
    from_calib = read_acfr_calib(tmp_path / "a.calib")
    write_opencv_stereo_yaml(tmp_path / "s.yaml", from_calib, layout=layout)
    from_yaml = read_opencv_stereo_yaml(tmp_path / "s.yaml")
    write_acfr_calib(tmp_path / "b.calib", from_yaml, 57)
    back = read_acfr_calib(tmp_path / "b.calib")
    ref = rectify(from_calib)
    for other in (from_yaml, back):
        for a, b in zip(ref, rectify(other)):
            assert np.array_equal(a, b)
    # and the rectified images are pixel-identical
    maps = [cv2.initUndistortRectifyMap(c.K_left, c.dist_left, rectify(c)[0], rectify(c)[2], c.image_size,
                                        cv2.CV_32FC1) for c in (from_calib, from_yaml)]
    assert np.array_equal(maps[0][0], maps[1][0]) and np.array_equal(maps[0][1], maps[1][1])


def test_oplab_yaml_holds_its_documented_keys(tmp_path):
    import cv2

    write_opencv_stereo_yaml(tmp_path / "s.yaml", make_calib())
    fs = cv2.FileStorage(str(tmp_path / "s.yaml"), cv2.FILE_STORAGE_READ)
    for side in ("left", "right"):
        n = fs.getNode(side)
        for key in ("image_width", "image_height", "camera_name", "camera_matrix", "distortion_coefficients",
                    "rectification_matrix", "projection_matrix"):
            assert not n.getNode(key).empty(), (side, key)
    E = fs.getNode("extrinsics").getNode("essential_matrix").mat()
    F = fs.getNode("extrinsics").getNode("fundamental_matrix").mat()
    fs.release()
    c = make_calib()
    # x_r^T F x_l = 0 for a point seen by both cameras
    X = np.array([0.05, -0.02, 1.5])
    xl = c.K_left @ X
    xr = c.K_right @ (c.right_R_left @ X + c.right_t_left_m)
    assert abs((xr / xr[2]) @ F @ (xl / xl[2])) < 1e-9
    assert np.linalg.matrix_rank(E, tol=1e-9) == 2


def test_yaml_bad_input_is_an_error(tmp_path):
    c = make_calib()
    c.right_R_left = c.right_R_left * 1.1
    write_opencv_stereo_yaml(tmp_path / "s.yaml", c)
    with pytest.raises(CalibrationError, match="extrinsics.rotation_matrix: rotation is not orthonormal"):
        read_opencv_stereo_yaml(tmp_path / "s.yaml")
    (tmp_path / "x.yaml").write_text("%YAML:1.0\nfoo: 1\n")
    with pytest.raises(CalibrationError, match="expected either maps left/right/extrinsics"):
        read_opencv_stereo_yaml(tmp_path / "x.yaml")
    with pytest.raises(CalibrationError, match="no such calibration file"):
        read_opencv_stereo_yaml(tmp_path / "none.yaml")


REAL = SHARED_DATA / "stereo_chessboard_opencv"


@pytest.mark.skipif(not (REAL / "intrinsics.yml").exists(), reason=f"shared test data absent: {REAL}")
def test_reads_the_real_opencv_sample_intrinsics(tmp_path):
    import cv2

    got = read_opencv_intrinsics(REAL / "intrinsics.yml")
    assert got["K_left"][0, 0] == pytest.approx(534.80326845051309)
    assert got["K_left"][0, 2] == pytest.approx(335.68643204394891)
    assert got["K_right"][1, 2] == pytest.approx(242.05324573376600)
    assert got["dist_left"][:2] == pytest.approx([0.29589439552724328, -1.0354662043042675])
    assert got["dist_right"][:2] == pytest.approx([-0.16916358306948096, -0.11214173641213163])
    # The sample ships without extrinsics.yml: the stereo reader says so, naming what it looked for.
    with pytest.raises(CalibrationError, match="has intrinsics .* but no R and T, and no extrinsics file"):
        read_opencv_stereo_yaml(REAL / "intrinsics.yml")
    # With an extrinsics file beside it (OpenCV stereo_calib's split layout) it becomes a full calibration.
    (tmp_path / "intrinsics.yml").write_bytes((REAL / "intrinsics.yml").read_bytes())
    fs = cv2.FileStorage(str(tmp_path / "extrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("R", np.eye(3))
    fs.write("T", np.array([[-0.0333], [0.0], [0.0]]))
    fs.release()
    calib = read_opencv_stereo_yaml(tmp_path / "intrinsics.yml", image_size=(640, 480))
    assert calib.baseline_m == pytest.approx(0.0333) and calib.image_size == (640, 480)
    assert np.array_equal(calib.K_right, got["K_right"])


def test_yaml_written_without_opencv_tags_and_xml_are_read(tmp_path):
    import yaml

    c = make_calib()
    m = lambda a: {"rows": int(np.shape(a)[0]), "cols": int(np.shape(a)[1]), "data": np.ravel(a).tolist()}  # noqa: E731
    doc = {"left": {"image_width": 64, "image_height": 48, "camera_matrix": m(c.K_left),
                    "distortion_coefficients": c.dist_left.tolist()},
           "right": {"image_width": 64, "image_height": 48, "camera_matrix": c.K_right.tolist(),
                     "distortion_coefficients": m(c.dist_right.reshape(1, 5))},
           "extrinsics": {"rotation_matrix": m(c.right_R_left), "translation_vector": c.right_t_left_m.tolist()}}
    (tmp_path / "plain.yaml").write_text(yaml.safe_dump(doc))
    _same_calib(read_opencv_stereo_yaml(tmp_path / "plain.yaml"), c)
    write_opencv_stereo_yaml(tmp_path / "s.xml", c)
    assert (tmp_path / "s.xml").read_text().startswith("<?xml")
    _same_calib(read_opencv_stereo_yaml(tmp_path / "s.xml"), c)


def test_unreadable_yaml_is_an_error_naming_the_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("left:\n  camera_matrix: [1, 2\n  other: {\n")
    with pytest.raises(CalibrationError, match=r"bad.yaml(:\d+)?: neither OpenCV FileStorage nor YAML could read it"):
        read_opencv_stereo_yaml(p)
    q = tmp_path / "hdr.yaml"  # OpenCV header + PyYAML-style block lists: only the fallback reads it
    q.write_text("%YAML:1.0\nM1:\n- [500, 0, 320]\n- [0, 500, 240]\n- [0, 0, 1]\nD1: [0, 0, 0, 0]\n"
                 "M2: [500, 0, 320, 0, 500, 240, 0, 0, 1]\nD2: [0, 0, 0, 0, 0]\nR:\n- 1\n- 0\n- 0\n- 0\n- 1\n- 0\n"
                 "- 0\n- 0\n- 1\nT: [-0.1, 0, 0]\nimage_width: 640\nimage_height: 480\n")
    c = read_opencv_stereo_yaml(q)
    assert c.K_left[1, 2] == 240 and c.baseline_m == pytest.approx(0.1) and c.image_size == (640, 480)
