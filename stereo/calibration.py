"""Stereo calibration from chessboard image pairs (OpenCV), with corner-order normalisation and view rejection.

1. Find the inner corners in both views (cv2.findChessboardCornersSB, falling back to findChessboardCorners with
   sub-pixel refinement).
2. Normalise the corner order: a symmetric board can be detected from either end; the order is made canonical
   (first corner top-left in the image) in each view, so both views list the same physical corners in the same order.
3. Calibrate each camera alone (initial intrinsics), then the pair jointly (cv2.stereoCalibrateExtended).
4. Reject views whose stereo RMS exceeds `max_view_rms_px` and 3x the median; redo until none is rejected.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from core.camera import StereoCalibration
from stereo.config import CalibrationConfig

logger = logging.getLogger(__name__)


@dataclass
class CalibrationResult:
    calib: StereoCalibration
    rms_px: float  # total stereo RMS reprojection error over the used views, both cameras
    view_rms_px: dict[str, tuple[float, float]]  # used view -> (left RMS, right RMS)
    rejected: dict[str, str] = field(default_factory=dict)  # view -> reason
    rms_left_px: float = float("nan")  # mono calibrations (initial intrinsics)
    rms_right_px: float = float("nan")

    def summary(self) -> dict:
        return {"rms_px": self.rms_px, "baseline_m": self.calib.baseline_m, "n_views": len(self.view_rms_px),
                "rms_left_mono_px": self.rms_left_px, "rms_right_mono_px": self.rms_right_px,
                "view_rms_px": {k: list(v) for k, v in self.view_rms_px.items()}, "rejected": dict(self.rejected)}


def board_points(cfg: CalibrationConfig) -> np.ndarray:
    """(cols*rows, 3) corner positions on the board (z = 0), m, in OpenCV's row-major detection order."""
    g = np.mgrid[0:cfg.pattern_cols, 0:cfg.pattern_rows].T.reshape(-1, 2)
    return np.column_stack([g * cfg.square_size_m, np.zeros(len(g))]).astype(np.float32)


def find_corners(grey: np.ndarray, cfg: CalibrationConfig) -> np.ndarray | None:
    """(cols*rows, 2) inner corners of an 8-bit grey image, or None when the board is not (fully) seen."""
    import cv2

    pattern = (cfg.pattern_cols, cfg.pattern_rows)
    ok, corners = cv2.findChessboardCorners(grey, pattern,
                                            cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if ok:
        corners = cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01))
    else:
        ok, corners = cv2.findChessboardCornersSB(grey, pattern, cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    return corners.reshape(-1, 2).astype(np.float64)


def normalise_corner_order(corners_left: np.ndarray, corners_right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Make both views list the same physical corners in the same order.

    A 9x6 board is symmetric under a 180 deg turn, so OpenCV may list its corners from either end, independently in
    each view. The two cameras see the board from nearly the same direction, so the board's first-to-last diagonal
    points the same way in both images when the orders agree. The left order is made canonical too (first corner
    nearest the image's top-left), which makes the reported board poses comparable between views.
    """
    cl = np.asarray(corners_left, dtype=np.float64)
    cr = np.asarray(corners_right, dtype=np.float64)
    if cl[0].sum() > cl[-1].sum():
        cl = cl[::-1].copy()
    if np.dot(cl[-1] - cl[0], cr[-1] - cr[0]) < 0:
        cr = cr[::-1].copy()
    return cl, cr


def calibrate_stereo(views: list[tuple[str, np.ndarray, np.ndarray]], cfg: CalibrationConfig = CalibrationConfig()
                     ) -> CalibrationResult:
    """Calibrate a stereo rig from chessboard views.

    Args:
        views: (name, left grey uint8 (H, W), right grey uint8 (H, W)) per view.
    Raises:
        CalibrationError: fewer than 3 usable views, or images of different sizes.
    """
    import cv2

    from core.errors import CalibrationError

    if not views:
        raise CalibrationError("no chessboard views given")
    size = (views[0][1].shape[1], views[0][1].shape[0])
    obj = board_points(cfg)
    names, pts_l, pts_r = [], [], []
    rejected: dict[str, str] = {}
    for name, left, right in views:
        if (left.shape[1], left.shape[0]) != size or (right.shape[1], right.shape[0]) != size:
            raise CalibrationError(f"{name}: image size {left.shape[1]}x{left.shape[0]} / "
                                   f"{right.shape[1]}x{right.shape[0]}, expected {size[0]}x{size[1]} like the first")
        cl = find_corners(left, cfg)
        cr = find_corners(right, cfg)
        if cl is None or cr is None:
            rejected[name] = "board not found in " + ("both views" if cl is None and cr is None else
                                                      "left view" if cl is None else "right view")
            continue
        cl, cr = normalise_corner_order(cl, cr)
        names.append(name)
        pts_l.append(cl.astype(np.float32))
        pts_r.append(cr.astype(np.float32))
    flags_mono = cv2.CALIB_FIX_K3 if cfg.fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-6)
    while True:
        if len(names) < 3:
            raise CalibrationError(f"only {len(names)} usable chessboard views (need 3); rejected: {rejected}")
        objs = [obj] * len(names)
        rms_l, K1, D1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None, flags=flags_mono, criteria=crit)
        rms_r, K2, D2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None, flags=flags_mono, criteria=crit)
        flags = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_K3 if cfg.fix_k3 else 0)
        out = cv2.stereoCalibrateExtended(objs, pts_l, pts_r, K1, D1, K2, D2, size, None, None, flags=flags,
                                          criteria=crit)
        rms, K1, D1, K2, D2, R, T = out[:7]
        per_view = np.asarray(out[-1]).reshape(-1, 2)
        view_rms = np.sqrt((per_view ** 2).mean(axis=1))
        med = float(np.median(view_rms))
        bad = [k for k, e in enumerate(view_rms) if e > cfg.max_view_rms_px and e > 3 * med]
        if not bad:
            break
        for k in sorted(bad, reverse=True):
            rejected[names[k]] = f"view RMS {view_rms[k]:.2f} px > {cfg.max_view_rms_px} px and 3x median {med:.2f}"
            logger.info("calibration: rejecting view %s (%s)", names[k], rejected[names[k]])
            del names[k], pts_l[k], pts_r[k]
    calib = StereoCalibration(size, K1, D1.ravel()[:5], K2, D2.ravel()[:5], R, T.ravel())
    logger.info("calibration: %d views, RMS %.3f px, baseline %.4f m, %d rejected", len(names), rms,
                calib.baseline_m, len(rejected))
    return CalibrationResult(calib, float(rms), {n: (float(a), float(b)) for n, (a, b) in zip(names, per_view)},
                             rejected, float(rms_l), float(rms_r))
