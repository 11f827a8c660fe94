"""Impossible calibration numbers are CalibrationErrors naming the file and the line: in a .calib the line of the
offending number, in a YAML file the line of its key."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from core.errors import CalibrationError
from core.formats.acfr_calib import read_acfr_calib, write_acfr_calib
from core.formats.opencv_yaml import read_opencv_stereo_yaml

from .conftest import make_calib

# 57-number .calib as written (one row per line): 1 count, 2 size, 3-5 K, 6 dist, 7-9 R, 10 t; camera 2 from 11.
# Per camera after the count: w h K(9) dist(5) R(9) t(3) = 28 numbers.
RIGHT = 1 + 28


def _calib(tmp_path, edit) -> tuple:
    p = tmp_path / "stereo.calib"
    write_acfr_calib(p, make_calib((1360, 1024)), 57)
    rows = [r.split() for r in p.read_text().splitlines()]
    flat = [(i, j) for i, r in enumerate(rows) for j in range(len(r))]
    for k, value in edit.items():
        i, j = flat[k]
        rows[i][j] = value
    p.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    return p, {k: flat[k][0] + 1 for k in edit}


@pytest.mark.parametrize("edit, match", [
    ({1 + 2 + 2: "nan"}, r"camera 1 \(left\): number 3 is nan, expected a finite number"),
    ({RIGHT + 2 + 9 + 1: "inf"}, r"camera 2 \(right\) distortion: number 2 is inf"),
    ({1 + 2: "-1632"}, r"camera 1 \(left\): camera matrix .* focal length fx = -1632 is not positive"),
    ({RIGHT + 2 + 4: "0"}, r"camera 2 \(right\): camera matrix .* focal length fy = 0 is not positive"),
    ({1 + 2 + 2: "9000"}, r"camera 1 \(left\): principal point cx = 9000 px is far outside the 1360 x 1024 image"),
    ({RIGHT + 2 + 5: "-800"}, r"camera 2 \(right\): principal point cy = -800 px is far outside"),
    ({RIGHT + 2 + 9 + 5 + 4: "1.2"}, r"camera 2 \(right\): rotation is not orthonormal"),
    ({RIGHT + 25: "0.0000001", RIGHT + 26: "0.0", RIGHT + 27: "0.0"}, r"camera 2 \(right\): stereo baseline \|t\| = 1e-07 m is below 1 mm"),
    ({RIGHT: "0"}, r"camera 2 \(right\): image size 0 x 1024 is not two positive integers"),
    ({2: "-5"}, r"camera 1 \(left\): image size 1360 x -5 is not two positive integers"),
])
def test_calib_numbers_name_file_and_line(tmp_path, edit, match):
    p, lines = _calib(tmp_path, edit)
    k = min(edit)
    with pytest.raises(CalibrationError) as e:
        read_acfr_calib(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and f"(line {lines[k]}, number {k + 1})" in msg, msg
    assert re.search(match, msg), msg


def test_calib_mirror_rotation_names_the_matrix(tmp_path):
    k = 1 + 2 + 9 + 5 + 8  # left R = diag(1, 1, -1)
    p, lines = _calib(tmp_path, {k: "-1"})
    with pytest.raises(CalibrationError, match=r"stereo.calib: camera 1 \(left\): rotation .* det = -1"):
        read_acfr_calib(p)


def _yaml_doc(calib) -> dict:
    return {"left": {"image_width": 1360, "image_height": 1024, "camera_matrix": calib.K_left.tolist(),
                     "distortion_coefficients": calib.dist_left.tolist()},
            "right": {"image_width": 1360, "image_height": 1024, "camera_matrix": calib.K_right.tolist(),
                      "distortion_coefficients": calib.dist_right.tolist()},
            "extrinsics": {"rotation_matrix": calib.right_R_left.tolist(),
                           "translation_vector": calib.right_t_left_m.tolist()}}


def _key_line(text: str, parent: str, key: str) -> int:
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"{parent}:"))
    return next(i for i in range(start, len(lines)) if lines[i].strip().startswith(f"{key}:")) + 1


@pytest.mark.parametrize("side, key, edit, match", [
    ("left", "camera_matrix", lambda d: d["left"]["camera_matrix"][0].__setitem__(2, float("nan")),
     r"left.camera_matrix: number 3 is nan"),
    ("right", "distortion_coefficients", lambda d: d["right"]["distortion_coefficients"].__setitem__(0, float("inf")),
     r"right.distortion_coefficients: number 1 is inf"),
    ("right", "camera_matrix", lambda d: d["right"]["camera_matrix"][0].__setitem__(0, -10.0),
     r"right.camera_matrix: camera matrix .* focal length fx = -10 is not positive"),
    ("left", "camera_matrix", lambda d: d["left"]["camera_matrix"][1].__setitem__(2, 5000.0),
     r"left.camera_matrix: principal point cy = 5000 px is far outside the 1360 x 1024 image"),
    ("extrinsics", "rotation_matrix", lambda d: d["extrinsics"]["rotation_matrix"][1].__setitem__(1, 0.9),
     r"extrinsics.rotation_matrix: rotation is not orthonormal"),
    ("extrinsics", "rotation_matrix", lambda d: d["extrinsics"].__setitem__("rotation_matrix",
                                                                             np.diag([1, 1, -1.0]).tolist()),
     r"extrinsics.rotation_matrix: rotation .* det = -1"),
    ("extrinsics", "translation_vector", lambda d: d["extrinsics"].__setitem__("translation_vector",
                                                                                [0.0005, 0, 0]),
     r"extrinsics.translation_vector: stereo baseline \|t\| = 0.0005 m is below 1 mm"),
    ("extrinsics", "translation_vector", lambda d: d["extrinsics"].__setitem__("translation_vector", [0, 0, 0]),
     r"baseline \|t\| = 0 m is below 1 mm"),
    ("right", "image_width", lambda d: d["right"].__setitem__("image_width", -640),
     r"right: image size -640 x 1024 is not two positive integers"),
    ("left", "image_height", lambda d: d["left"].__setitem__("image_height", 0),
     r"left: image size 1360 x 0 is not two positive integers"),
])
def test_yaml_numbers_name_file_and_key_line(tmp_path, side, key, edit, match):
    doc = _yaml_doc(make_calib((1360, 1024)))
    edit(doc)
    p = tmp_path / "stereo.yaml"
    p.write_text(yaml.safe_dump(doc))
    line = _key_line(p.read_text(), side, key)
    with pytest.raises(CalibrationError, match=match) as e:
        read_opencv_stereo_yaml(p)
    assert str(e.value).startswith(f"{p}: ") and str(e.value).endswith(f"(line {line})"), str(e.value)


def test_opencv_written_yaml_names_the_key_line(tmp_path):
    """Through OpenCV's own YAML (`%YAML:1.0`, !!opencv-matrix) the line is still the key's."""
    from core.formats.opencv_yaml import write_opencv_stereo_yaml

    c = make_calib((1360, 1024))
    c.right_t_left_m = np.array([0.0002, 0.0, 0.0])
    p = tmp_path / "s.yaml"
    write_opencv_stereo_yaml(p, c, layout="opencv")
    line = next(i for i, ln in enumerate(p.read_text().splitlines(), 1) if ln.startswith("T:"))
    with pytest.raises(CalibrationError, match=rf"s.yaml: T: stereo baseline .* below 1 mm.* \(line {line}\)"):
        read_opencv_stereo_yaml(p)


def test_valid_calibrations_read_exactly(tmp_path):
    """The checks change nothing for a good file: .calib and both YAML layouts give the same numbers."""
    c = make_calib((1360, 1024))
    write_acfr_calib(tmp_path / "a.calib", c, 57)
    a = read_acfr_calib(tmp_path / "a.calib")
    from core.formats.opencv_yaml import write_opencv_stereo_yaml

    for layout in ("oplab", "opencv"):
        write_opencv_stereo_yaml(tmp_path / f"{layout}.yaml", a, layout=layout)
        b = read_opencv_stereo_yaml(tmp_path / f"{layout}.yaml")
        for k in ("K_left", "dist_left", "K_right", "dist_right", "right_R_left", "right_t_left_m"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), (layout, k)
        assert a.image_size == b.image_size
