"""ACFR `.calib` stereo calibration files (structured `calibFile.cpp`): whitespace-separated numbers only.

The reader counts the numeric tokens to pick the variant:

* 55 numbers: no k3;  57: each camera has k3;  100: 57 plus rectification (left R 9, right R 9, rectified K 9, Q 16).

Layout: number of cameras (2), then per camera: width height, K (9, row-major, [fx 0 cx; 0 fy cy; 0 0 1]),
k1 k2 p1 p2 [k3], R (9, row-major), t (3, metres). Camera 1 is the left camera (R = I, t = 0 in ACFR files);
camera 2's R, t map left-camera points into the right camera (OpenCV `X_right = R X_left + t`). When camera 1 is
not the identity, each camera's R, t are read as cam_T_common and the left->right transform is composed from them.
Comments are not allowed (ACFR's reader would stop at them), so the writer writes numbers only.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from pipeline.atomic import atomic_write_text
from pipeline.errors import CalibrationError
from stereo.camera import StereoCalibration

logger = logging.getLogger(__name__)

VARIANTS = (55, 57, 100)


def _fmt(values) -> str:
    return " ".join(repr(float(v)) if float(v) != int(float(v)) or abs(float(v)) > 1e15 else str(int(float(v)))
                    for v in np.ravel(values))


def write_acfr_calib(path: str | os.PathLike, calib: StereoCalibration, variant: int = 57) -> None:
    """Write `calib` as an ACFR `.calib` with 55 (no k3), 57 (k3) or 100 (k3 + rectification) numbers."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant}")
    if variant == 55 and (abs(calib.dist_left[4:5]).sum() > 0 or abs(calib.dist_right[4:5]).sum() > 0):
        logger.warning("write_acfr_calib: variant 55 has no k3; dropping non-zero k3 of %s", path)
    nd = 4 if variant == 55 else 5
    size_r = calib.image_size_right or calib.image_size
    lines = ["2"]
    for size, K, dist, R, t in ((calib.image_size, calib.K_left, calib.dist_left, np.eye(3), np.zeros(3)),
                                (size_r, calib.K_right, calib.dist_right, calib.right_R_left, calib.right_t_left_m)):
        d = np.zeros(5)
        d[: min(5, len(dist))] = dist[:5]
        lines += [f"{int(size[0])} {int(size[1])}", *(_fmt(row) for row in np.asarray(K)), _fmt(d[:nd]),
                  *(_fmt(row) for row in np.asarray(R)), _fmt(t)]
    if variant == 100:
        R1, R2, P1, P2, Q = rectify(calib)
        lines += [*(_fmt(r) for r in R1), *(_fmt(r) for r in R2), *(_fmt(r) for r in P1[:, :3]),
                  *(_fmt(r) for r in Q)]
    atomic_write_text(path, "\n".join(lines) + "\n")


def rectify(calib: StereoCalibration, alpha: float = 0.0):
    """cv2.stereoRectify of a calibration: (R1, R2, P1, P2, Q)."""
    import cv2

    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(calib.K_left, calib.dist_left, calib.K_right, calib.dist_right,
                                                tuple(calib.image_size), calib.right_R_left,
                                                calib.right_t_left_m.reshape(3, 1), alpha=alpha,
                                                flags=cv2.CALIB_ZERO_DISPARITY)
    return R1, R2, P1, P2, Q


def check_camera_matrix(K: np.ndarray, where: str) -> None:
    """CalibrationError unless K = [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0."""
    K = np.asarray(K, dtype=float)
    ok = K.shape == (3, 3) and np.all(np.isfinite(K)) and abs(K[1, 0]) < 1e-9 and abs(K[2, 0]) < 1e-9 \
        and abs(K[2, 1]) < 1e-9 and abs(K[2, 2] - 1) < 1e-9 and K[0, 0] > 0 and K[1, 1] > 0
    if not ok:
        raise CalibrationError(f"{where}: camera matrix {np.array2string(K.ravel(), precision=4)} is not "
                               "[fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0")
    if abs(K[0, 1]) > 1e-6 * K[0, 0]:
        logger.warning("%s: camera matrix has skew %g (ignored by most tools)", where, K[0, 1])


def check_rotation(R: np.ndarray, where: str, tol: float = 1e-4) -> None:
    """CalibrationError unless R is orthonormal with determinant +1 (to `tol`)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise CalibrationError(f"{where}: rotation must be 3x3 finite numbers, got shape {R.shape}")
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if err > tol or abs(det - 1) > tol:
        raise CalibrationError(f"{where}: rotation is not orthonormal with det +1 (max |R R^T - I| = {err:.3g}, "
                               f"det = {det:.6f}); expected a proper rotation matrix")


def read_acfr_calib(path: str | os.PathLike) -> StereoCalibration:
    """Read an ACFR `.calib` (55/57/100 numbers), validating K, the camera count and the rotations."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    values: list[float] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            try:
                values.append(float(tok))
            except ValueError:
                raise CalibrationError(f"{path}:{lineno}: {tok!r} is not a number; an ACFR .calib holds numbers "
                                       "only (no comments)") from None
    n = len(values)
    if n not in VARIANTS:
        hint = " (89 numbers is the old 'stefs calib' variant, which is not supported)" if n == 89 else ""
        raise CalibrationError(f"{path}: has {n} numbers, expected 55 (no k3), 57 (k3) or 100 "
                               f"(k3 + rectification){hint}")
    v = np.asarray(values)
    if int(v[0]) != 2 or v[0] != int(v[0]):
        raise CalibrationError(f"{path}: first number is the camera count, expected 2, got {v[0]:g}")
    nd = 4 if n == 55 else 5
    per = 2 + 9 + nd + 9 + 3
    cams = []
    for c in range(2):
        o = 1 + c * per
        size = (v[o], v[o + 1])
        if size[0] <= 0 or size[1] <= 0 or size[0] != int(size[0]) or size[1] != int(size[1]):
            raise CalibrationError(f"{path}: camera {c + 1} image size {size[0]:g} x {size[1]:g} is not two "
                                   "positive integers")
        K = v[o + 2: o + 11].reshape(3, 3)
        dist = np.zeros(5)
        dist[:nd] = v[o + 11: o + 11 + nd]
        R = v[o + 11 + nd: o + 20 + nd].reshape(3, 3)
        t = v[o + 20 + nd: o + 23 + nd]
        side = "left" if c == 0 else "right"
        check_camera_matrix(K, f"{path}: camera {c + 1} ({side})")
        check_rotation(R, f"{path}: camera {c + 1} ({side})")
        cams.append(((int(size[0]), int(size[1])), K, dist, R, t))
    (size_l, K_l, d_l, R_l, t_l), (size_r, K_r, d_r, R_r, t_r) = cams
    # cam_T_common for each camera: right_T_left = right_T_common @ inv(left_T_common).
    right_R_left = R_r @ R_l.T
    right_t_left = t_r - right_R_left @ t_l
    if np.linalg.norm(right_t_left) <= 0:
        raise CalibrationError(f"{path}: the stereo baseline is zero; expected the right camera's translation")
    if np.linalg.norm(right_t_left) > 10:
        raise CalibrationError(f"{path}: baseline {np.linalg.norm(right_t_left):.3f} m is implausible; an ACFR "
                               ".calib holds translations in metres")
    if n == 100:
        for k, name in ((1 + 2 * per, "left rectification R"), (1 + 2 * per + 9, "right rectification R")):
            check_rotation(v[k: k + 9].reshape(3, 3), f"{path}: {name}")
    return StereoCalibration(size_l, K_l, d_l, K_r, d_r, right_R_left, right_t_left,
                             image_size_right=None if size_r == size_l else size_r)
