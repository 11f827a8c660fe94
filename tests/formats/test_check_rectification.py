"""`seafloor check` measures the calibration on the images: rectified SIFT matches of a textured plane."""

from __future__ import annotations

import numpy as np

from core.frames import rot_x
from pipeline.inspect_dive import feature_rectification_error
from core.camera import StereoCalibration

W, H, F = 480, 360, 420.0


def _calib(right_R_left=np.eye(3)) -> StereoCalibration:
    K = [[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1]]
    return StereoCalibration((W, H), K, np.zeros(5), K, np.zeros(5), right_R_left, [-0.07, 0.0, 0.0])


def _texture(seed=0) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((H, W), np.float32)
    for s in (2, 5, 11):
        img += cv2.resize(rng.random((H // s + 1, W // s + 1)).astype(np.float32), (W, H),
                          interpolation=cv2.INTER_CUBIC)
    return img


def _pair(calib: StereoCalibration, depth_m=2.0, seed=0):
    """Left: a fronto-parallel textured plane at depth_m; right: the same plane seen through the true extrinsics."""
    import cv2

    left = _texture(seed)
    n = np.array([[0.0, 0.0, 1.0]])
    Hm = calib.K_right @ (calib.right_R_left + calib.right_t_left_m[:, None] @ n / depth_m) @ np.linalg.inv(calib.K_left)
    right = cv2.warpPerspective(left, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return left, right


def test_correct_calibration_has_subpixel_vertical_disparity():
    truth = _calib()
    fe = feature_rectification_error(truth, [_pair(truth, seed=s) for s in range(2)])
    assert fe["n_matches"] > 200
    assert fe["dy_median_px"] < 0.15


def test_a_wrong_calibration_shows_as_vertical_disparity():
    truth = _calib(rot_x(np.deg2rad(0.6)))  # right camera pitched by 0.6 deg
    wrong = _calib()  # ... but the calibration file says it is not
    fe = feature_rectification_error(wrong, [_pair(truth, seed=s) for s in range(2)])
    expected = F * np.tan(np.deg2rad(0.6))  # ~4.4 px
    assert fe["n_matches"] > 100
    assert abs(fe["dy_median_px"] - expected) < 0.5
    good = feature_rectification_error(truth, [_pair(truth, seed=s) for s in range(2)])
    assert good["dy_median_px"] < 0.15


def test_check_warns_when_the_calibration_does_not_fit_the_images(tmp_path, capsys):
    import cv2

    from pipeline.cli import main
    from core.formats.acfr_calib import write_acfr_calib

    from .conftest import make_nav, write_acfr_dive

    nav = make_nav(n_pairs=4)
    dive = write_acfr_dive(tmp_path / "d", nav=nav, size=(W, H))
    truth = _calib(rot_x(np.deg2rad(0.6)))
    imdir = dive / "i20240512_031500_cv"
    for i, (ln, rn) in enumerate(zip(nav.images.left, nav.images.right)):
        left, right = _pair(truth, seed=i)
        scale = 60000 / max(left.max(), right.max())
        cv2.imwrite(str(imdir / ln), (left * scale).astype(np.uint16))  # a grey "mosaic" demosaics to ~grey
        cv2.imwrite(str(imdir / rn), (right * scale).astype(np.uint16))
    write_acfr_calib(dive / "calib" / "stereo.calib", _calib(), 57)
    assert main(["init", str(dive)]) == 0
    capsys.readouterr()
    assert main(["check", str(dive)]) == 0  # a warning, not fatal
    out = capsys.readouterr().out
    assert "rectified SIFT matches:" in out and "the calibration does not fit the images" in out
    write_acfr_calib(dive / "calib" / "stereo.calib", truth, 57)
    assert main(["check", str(dive)]) == 0
    out = capsys.readouterr().out
    assert "rectified SIFT matches:" in out and "does not fit" not in out
