"""The numeric checks that every stereo calibration reader applies before building a StereoCalibration.

Both readers (ACFR `.calib`, OpenCV YAML/XML) describe their numbers as named parts and say where each number sits
(`locate(part, flat_index) -> line or (line, number) or None`); the errors then name the file, the part and that
line: the line of the Nth number of a `.calib`, the line of the key in a YAML file. The line goes at the end,
`<file>: <part>: <problem> (line L[, number N])`, so the part follows the file name as in earlier messages.

Parts (any may be absent): `left.size`, `right.size` (w, h), `left.K`, `right.K` (3x3), `left.dist`, `right.dist`,
`R` (right_R_left) and `t` (right_t_left, m), plus extra rotations (`rotations=`) and plain numbers that must only
be finite (any other name, e.g. a .calib's rectification data).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from core.errors import CalibrationError

logger = logging.getLogger(__name__)

ROTATION_TOL = 1e-4
"""max |R R^T - I| and |det R - 1| of a rotation (17-digit files are at 1e-16; 6-digit ones at 1e-6)."""
MIN_BASELINE_M = 1e-3
MAX_BASELINE_M = 10.0
PRINCIPAL_POINT_MARGIN = 0.5
"""cx, cy may lie outside the image by at most this fraction of its width / height."""

Locate = Callable[[str, int], "int | tuple[int, int] | None"]


def _where(loc) -> str:
    """' (line L)' / ' (line L, number N)' / ''."""
    if not loc:
        return ""
    if isinstance(loc, tuple):
        return f" (line {loc[0]}, number {loc[1]})"
    return f" (line {loc})"


class CalibrationChecks:
    """Checks of one calibration file; `label(part)` names a part in messages, `locate` gives its lines."""

    def __init__(self, path: str | Path, locate: Locate | None = None, labels: dict[str, str] | None = None):
        self.path = path
        self.locate = locate or (lambda part, i: None)
        self.labels = labels or {}

    def label(self, part: str) -> str:
        return self.labels.get(part, part)

    def fail(self, part: str, index: int, msg: str) -> None:
        label = self.label(part)
        raise CalibrationError(f"{self.path}: {label + ': ' if label else ''}{msg}{_where(self.locate(part, index))}")

    def finite(self, part: str, values) -> np.ndarray:
        a = np.asarray(values, dtype=float)
        bad = np.flatnonzero(~np.isfinite(a.ravel()))
        if len(bad):
            i = int(bad[0])
            self.fail(part, i, f"number {i + 1} is {a.ravel()[i]}, expected a finite number")
        return a

    def image_size(self, part: str, size) -> tuple[int, int]:
        s = self.finite(part, size).ravel()
        for i, x in enumerate(s[:2]):
            if x <= 0 or x != int(x) or x > 1 << 20:
                self.fail(part, i, f"image size {s[0]:g} x {s[1]:g} is not two positive integers")
        return int(s[0]), int(s[1])

    def camera_matrix(self, part: str, K, size: tuple[int, int] | None = None) -> np.ndarray:
        """K = [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0 and the principal point near the image."""
        K = self.finite(part, K)
        if K.shape != (3, 3):
            self.fail(part, 0, f"camera matrix has shape {K.shape}, expected 3x3")
        for i, j in ((0, 0), (1, 1)):
            if K[i, j] <= 0:
                self.fail(part, 3 * i + j, f"camera matrix {np.array2string(K.ravel(), precision=4, max_line_width=10**6)}: focal length "
                                           f"{'fx' if i == 0 else 'fy'} = {K[i, j]:g} is not positive")
        for (i, j), want in (((1, 0), 0.0), ((2, 0), 0.0), ((2, 1), 0.0), ((2, 2), 1.0)):
            if abs(K[i, j] - want) >= 1e-9:
                self.fail(part, 3 * i + j, f"camera matrix {np.array2string(K.ravel(), precision=4, max_line_width=10**6)} is not "
                                           "[fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0")
        if abs(K[0, 1]) > 1e-6 * K[0, 0]:
            logger.warning("%s: %s has skew %g (ignored by most tools)", self.path, self.label(part), K[0, 1])
        if size is not None:
            m = PRINCIPAL_POINT_MARGIN
            for k, (c, n, name) in enumerate(((K[0, 2], size[0], "cx"), (K[1, 2], size[1], "cy"))):
                if not -m * n <= c <= (1 + m) * n:
                    self.fail(part, 2 + 3 * k, f"principal point {name} = {c:g} px is far outside the "
                                               f"{size[0]} x {size[1]} image")
        return K

    def rotation(self, part: str, R) -> np.ndarray:
        """Orthonormal with det +1; the error names the line of the entry that spoils it most."""
        R = self.finite(part, R)
        if R.shape != (3, 3):
            self.fail(part, 0, f"rotation has shape {R.shape}, expected 3x3")
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        det = float(np.linalg.det(R))
        if err > ROTATION_TOL or abs(det - 1) > ROTATION_TOL:
            # A single wrong entry spoils both its row's and its column's norm.
            dev_r = np.abs(np.linalg.norm(R, axis=1) - 1)
            dev_c = np.abs(np.linalg.norm(R, axis=0) - 1)
            i, j = np.unravel_index(int(np.argmax(dev_r[:, None] + dev_c[None, :])), (3, 3))
            idx = 3 * int(i) + int(j) if err > ROTATION_TOL else 0
            self.fail(part, idx, f"rotation is not orthonormal with det +1 (max |R R^T - I| = {err:.3g}, "
                                 f"det = {det:.6f}); expected a proper rotation matrix")
        return R

    def baseline(self, part: str, t) -> np.ndarray:
        t = self.finite(part, t).ravel()
        if t.shape != (3,):
            self.fail(part, 0, f"translation has {t.size} values, expected 3")
        b = float(np.linalg.norm(t))
        i = int(np.argmax(np.abs(t)))
        if b < MIN_BASELINE_M:
            self.fail(part, i, f"stereo baseline |t| = {b:.4g} m is below {MIN_BASELINE_M * 1000:g} mm; expected "
                               "the right camera's translation in metres")
        if b > MAX_BASELINE_M:
            self.fail(part, i, f"stereo baseline |t| = {b:.4g} m is implausible (over {MAX_BASELINE_M:g} m); "
                               "expected a translation in metres")
        return t


def check_stereo(path: str | Path, parts: dict, *, locate: Locate | None = None, labels: dict[str, str] | None = None,
                 rotations: Iterable[str] = ()) -> None:
    """Every check on a stereo calibration's parts (see the module docstring), in file order of importance:
    non-finite numbers first (anywhere), then sizes, camera matrices, rotations and the baseline."""
    c = CalibrationChecks(path, locate, labels)
    for part, v in parts.items():
        if v is not None:
            c.finite(part, v)
    sizes = {}
    for side in ("left", "right"):
        if parts.get(f"{side}.size") is not None:
            sizes[side] = c.image_size(f"{side}.size", parts[f"{side}.size"])
    for side in ("left", "right"):
        if parts.get(f"{side}.K") is not None:
            c.camera_matrix(f"{side}.K", parts[f"{side}.K"], sizes.get(side, sizes.get("left")))
    for part in (*rotations, "R"):
        if parts.get(part) is not None:
            c.rotation(part, parts[part])
    if parts.get("t") is not None:
        c.baseline("t", parts["t"])
