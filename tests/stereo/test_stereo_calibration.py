"""Chessboard stereo calibration on OpenCV's real sample images, against OpenCV's own reference procedure."""

from __future__ import annotations

import numpy as np
import pytest

from stereo.calibration import board_points, calibrate_stereo, find_corners, normalise_corner_order
from stereo.config import CalibrationConfig


def _views(d):
    import cv2

    return [(p.name, cv2.imread(str(p), 0), cv2.imread(str(p).replace("left", "right"), 0))
            for p in sorted(d.glob("left*.jpg"))]


def _reference_baseline_m(views, cfg) -> float:
    """OpenCV's samples/cpp/stereo_calib.cpp procedure (its flags), which produced the data's intrinsics.yml.

    intrinsics.yml holds no R/T, and its D1/D2 lack the rational model's k6 the sample fits, so the extrinsics are
    recomputed here with the sample's exact flags.
    """
    import cv2

    obj, L, R = board_points(cfg), [], []
    for _, left, right in views:
        a, b = normalise_corner_order(find_corners(left, cfg), find_corners(right, cfg))
        L.append(a.astype(np.float32))
        R.append(b.astype(np.float32))
    objs = [obj] * len(L)
    M1 = cv2.initCameraMatrix2D(objs, L, (640, 480), 0)
    M2 = cv2.initCameraMatrix2D(objs, R, (640, 480), 0)
    flags = (cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_USE_INTRINSIC_GUESS
             | cv2.CALIB_SAME_FOCAL_LENGTH | cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4
             | cv2.CALIB_FIX_K5)
    out = cv2.stereoCalibrate(objs, L, R, M1, None, M2, None, (640, 480), flags=flags,
                              criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-5))
    return float(np.linalg.norm(out[6]))


def test_calibration_opencv_chessboard_within_reference(stereo_data):
    import cv2

    d = stereo_data("stereo_chessboard_opencv")
    views = _views(d)
    cfg = CalibrationConfig()
    res = calibrate_stereo(views, cfg)
    assert res.rms_px < 0.5, res.rms_px
    assert len(res.view_rms_px) >= 10
    ref = _reference_baseline_m(views, cfg)
    assert abs(res.calib.baseline_m - ref) / ref < 0.01, (res.calib.baseline_m, ref)
    # and against the published intrinsics (same focal length as OpenCV's reference within 0.5%)
    fs = cv2.FileStorage(str(d / "intrinsics.yml"), cv2.FILE_STORAGE_READ)
    fx_ref = fs.getNode("M1").mat()[0, 0]
    assert abs(res.calib.K_left[0, 0] - fx_ref) / fx_ref < 0.005
    # rectified rows agree: the corners of a view land on the same rectified row in both cameras
    from stereo.rectify import rectify

    rect = rectify(res.calib)
    name, left, right = views[0]
    a, b = normalise_corner_order(find_corners(left, cfg), find_corners(right, cfg))
    dv = rect.rectify_points(a, "left")[:, 1] - rect.rectify_points(b, "right")[:, 1]
    assert np.abs(dv).mean() < 0.5


def test_corner_order_normalised_between_views():
    rng = np.random.default_rng(0)
    c = np.column_stack([np.tile(np.arange(9), 6) * 20.0 + 100, np.repeat(np.arange(6), 9) * 20.0 + 80])
    left, right = normalise_corner_order(c + rng.normal(0, 0.1, c.shape), (c - [30, 0])[::-1])
    assert np.allclose(right, c - [30, 0])
    assert left[0].sum() < left[-1].sum()


def test_calibration_rejects_too_few_views():
    from core.errors import CalibrationError

    blank = np.zeros((120, 160), np.uint8)
    with pytest.raises(CalibrationError, match="usable chessboard views"):
        calibrate_stereo([("a", blank, blank)], CalibrationConfig())


def test_calibrate_command_writes_products(stereo_data, tmp_path):
    from core.formats.acfr_calib import read_acfr_calib
    from pipeline.commands import calibrate

    d = stereo_data("stereo_chessboard_opencv")
    import argparse

    p = argparse.ArgumentParser()
    calibrate.add_arguments(p)
    args = p.parse_args([str(d), str(tmp_path), "--left", "left0[1-6].jpg", "--right", "right0[1-6].jpg"])
    assert calibrate.run(args) == 0
    calib = read_acfr_calib(tmp_path / "stereo.calib")
    assert 0.08 < calib.baseline_m < 0.087
    assert (tmp_path / "stereo.yaml").exists() and (tmp_path / "calibration_report.json").exists()
