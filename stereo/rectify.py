"""Stereo rectification of a calibrated rig: the rectifying rotations, projections and per-pixel maps.

Rectified frames (OpenCV stereoRectify with CALIB_ZERO_DISPARITY): both cameras share fx = fy = f and (cx, cy), rows
are epipolar lines, and a point at depth Z has disparity d = u_left - u_right = f B / Z. `R1` maps the original left
camera frame into the rectified left frame: X_rect = R1 X_left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.camera import StereoCalibration


@dataclass
class Rectification:
    calib: StereoCalibration
    R1: np.ndarray  # (3, 3) rect_left_R_left
    R2: np.ndarray  # (3, 3) rect_right_R_right
    P1: np.ndarray  # (3, 4)
    P2: np.ndarray  # (3, 4)
    Q: np.ndarray  # (4, 4)
    _maps: tuple | None = field(default=None, repr=False)

    @property
    def f_px(self) -> float:
        return float(self.P1[0, 0])

    @property
    def cx_px(self) -> float:
        return float(self.P1[0, 2])

    @property
    def cy_px(self) -> float:
        return float(self.P1[1, 2])

    @property
    def baseline_m(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])

    @property
    def K_rect(self) -> np.ndarray:
        return self.P1[:, :3].copy()

    def rectify_points(self, uv_px: np.ndarray, side: str) -> np.ndarray:
        """Original (distorted) pixel coordinates (N, 2) of one camera -> rectified pixel coordinates (N, 2)."""
        import cv2

        uv = np.ascontiguousarray(np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2))
        if len(uv) == 0:
            return np.zeros((0, 2))
        if side == "left":
            out = cv2.undistortPoints(uv, self.calib.K_left, self.calib.dist_left, R=self.R1, P=self.P1)
        elif side == "right":
            out = cv2.undistortPoints(uv, self.calib.K_right, self.calib.dist_right, R=self.R2, P=self.P2)
        else:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return out.reshape(-1, 2)

    def unrectify_points_left(self, uv_rect_px: np.ndarray) -> np.ndarray:
        """Rectified left pixel coordinates -> original (distorted) left pixel coordinates."""
        import cv2

        uv = np.asarray(uv_rect_px, dtype=np.float64).reshape(-1, 2)
        rays = np.column_stack([(uv[:, 0] - self.cx_px) / self.f_px, (uv[:, 1] - self.cy_px) / self.f_px,
                                np.ones(len(uv))]) @ self.R1  # rect -> original left frame (R1^T x, as rows)
        out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.calib.K_left,
                                   self.calib.dist_left)
        return out.reshape(-1, 2)

    def maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Remap tables (left x, left y, right x, right y) for cv2.remap, computed once."""
        import cv2

        if self._maps is None:
            size = self.calib.image_size
            m1 = cv2.initUndistortRectifyMap(self.calib.K_left, self.calib.dist_left, self.R1, self.P1, size,
                                             cv2.CV_32FC1)
            m2 = cv2.initUndistortRectifyMap(self.calib.K_right, self.calib.dist_right, self.R2, self.P2,
                                             self.calib.image_size_right or size, cv2.CV_32FC1)
            self._maps = (m1[0], m1[1], m2[0], m2[1])
        return self._maps

    def rectify_images(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        m1x, m1y, m2x, m2y = self.maps()
        return (cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR), cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR))


def rectify(calib: StereoCalibration, alpha: float = 0.0) -> Rectification:
    """Rectification of `calib` (at its own image size)."""
    import cv2

    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(calib.K_left, calib.dist_left, calib.K_right, calib.dist_right,
                                                calib.image_size, calib.right_R_left, calib.right_t_left_m.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    if P2[0, 3] > 0:
        # right camera to the left of the left camera (t_x > 0): mirror so that disparity stays positive is not
        # possible; such a rig is configured with left/right swapped.
        from core.errors import CalibrationError

        raise CalibrationError(f"the right camera is left of the left camera (t = {calib.right_t_left_m}); "
                               "swap the cameras in the calibration")
    return Rectification(calib, R1, R2, P1, P2, Q)
