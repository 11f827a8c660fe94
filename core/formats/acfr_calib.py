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

from core.atomic import atomic_write_text
from core.errors import CalibrationError
from core.formats.calib_checks import CalibrationChecks, check_stereo
from core.formats.textio import parse_float, read_text
from core.camera import StereoCalibration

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
    """CalibrationError unless K = [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0 (`where` starts the message)."""
    CalibrationChecks(where, labels={"K": ""}).camera_matrix("K", K)


def check_rotation(R: np.ndarray, where: str, tol: float | None = None) -> None:
    """CalibrationError unless R is orthonormal with determinant +1 (to calib_checks.ROTATION_TOL)."""
    CalibrationChecks(where, labels={"R": ""}).rotation("R", R)


def read_acfr_calib(path: str | os.PathLike) -> StereoCalibration:
    """Read an ACFR `.calib` (55/57/100 numbers), validating K, the camera count and the rotations."""
    path = Path(path)
    text = read_text(path, CalibrationError, "calibration file", controls=False)
    values: list[float] = []
    line_of: list[int] = []  # the line of each number, for the errors
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            x = parse_float(tok)
            if x is None:
                raise CalibrationError(f"{path}:{lineno}: {tok[:40]!r} is not a number; an ACFR .calib holds "
                                       "numbers only (no comments)")
            values.append(x)
            line_of.append(lineno)
    n = len(values)
    if n not in VARIANTS:
        hint = " (89 numbers is the old 'stefs calib' variant, which is not supported)" if n == 89 else ""
        raise CalibrationError(f"{path}: has {n} numbers, expected 55 (no k3), 57 (k3) or 100 "
                               f"(k3 + rectification){hint}")
    v = np.asarray(values)
    nd = 4 if n == 55 else 5
    per = 2 + 9 + nd + 9 + 3
    offsets = {"count": (0, 1)}
    for c, side in enumerate(("left", "right")):
        o = 1 + c * per
        offsets.update({f"{side}.size": (o, 2), f"{side}.K": (o + 2, 9), f"{side}.dist": (o + 11, nd),
                        f"{side}.R": (o + 11 + nd, 9), f"{side}.t": (o + 20 + nd, 3)})
    if n == 100:
        o = 1 + 2 * per
        offsets.update({"rect.R1": (o, 9), "rect.R2": (o + 9, 9), "rect.K": (o + 18, 9), "rect.Q": (o + 27, 16)})
    parts = {k: v[o: o + m] for k, (o, m) in offsets.items()}
    offsets["t"] = offsets["right.t"]  # the composed baseline is reported on the right camera's t

    def locate(part: str, i: int) -> tuple[int, int]:
        k = offsets[part][0] + i
        return line_of[k], k + 1

    labels = {"count": "camera count", "left.size": "camera 1 (left)", "right.size": "camera 2 (right)",
              "left.K": "camera 1 (left)", "right.K": "camera 2 (right)", "left.dist": "camera 1 (left) distortion",
              "right.dist": "camera 2 (right) distortion", "left.R": "camera 1 (left)", "right.R": "camera 2 (right)",
              "left.t": "camera 1 (left) translation", "right.t": "camera 2 (right) translation",
              "t": "camera 2 (right)", "rect.R1": "left rectification R", "rect.R2": "right rectification R",
              "rect.K": "rectified camera matrix", "rect.Q": "Q matrix"}
    checks = CalibrationChecks(path, locate, labels)
    for part, x in parts.items():  # non-finite numbers first: everything below converts to int or compares
        checks.finite(part, x)
    if v[0] != 2:
        raise CalibrationError(f"{path}: first number is the camera count, expected 2, got {v[0]:g} (line "
                               f"{line_of[0]}, number 1)")
    shaped = {**parts, "left.K": parts["left.K"].reshape(3, 3), "right.K": parts["right.K"].reshape(3, 3),
              "left.R": parts["left.R"].reshape(3, 3), "right.R": parts["right.R"].reshape(3, 3)}
    rot = ["left.R", "right.R"]
    if n == 100:
        shaped["rect.R1"], shaped["rect.R2"] = parts["rect.R1"].reshape(3, 3), parts["rect.R2"].reshape(3, 3)
        rot += ["rect.R1", "rect.R2"]
    R_l, R_r, t_l, t_r = shaped["left.R"], shaped["right.R"], parts["left.t"], parts["right.t"]
    # cam_T_common for each camera: right_T_left = right_T_common @ inv(left_T_common).
    right_R_left = R_r @ R_l.T
    shaped["t"] = t_r - right_R_left @ t_l
    check_stereo(path, shaped, locate=locate, labels=labels, rotations=rot)
    size_l = (int(v[1]), int(v[2]))
    size_r = (int(parts["right.size"][0]), int(parts["right.size"][1]))
    d_l, d_r = np.zeros(5), np.zeros(5)
    d_l[:nd], d_r[:nd] = parts["left.dist"], parts["right.dist"]
    return StereoCalibration(size_l, shaped["left.K"], d_l, shaped["right.K"], d_r, right_R_left, shaped["t"],
                             image_size_right=None if size_r == size_l else size_r)
