"""The stereo camera model shared by the readers, the simulator, stereo and meshing.

OpenCV conventions: pixel (u, v) with u right and v down, K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], distortion
(k1, k2, p1, p2, k3), and the extrinsics map left-camera points into the right camera: X_right = R X_left + t (m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StereoCalibration:
    image_size: tuple[int, int]  # (width, height) px, same for both cameras
    K_left: np.ndarray  # (3, 3)
    dist_left: np.ndarray  # (5,) k1 k2 p1 p2 k3
    K_right: np.ndarray
    dist_right: np.ndarray
    right_R_left: np.ndarray  # (3, 3)
    right_t_left_m: np.ndarray  # (3,)
    image_size_right: tuple[int, int] | None = None  # when the right camera differs

    def __post_init__(self) -> None:
        self.K_left = np.asarray(self.K_left, dtype=float).reshape(3, 3)
        self.K_right = np.asarray(self.K_right, dtype=float).reshape(3, 3)
        self.dist_left = np.asarray(self.dist_left, dtype=float).ravel()
        self.dist_right = np.asarray(self.dist_right, dtype=float).ravel()
        self.right_R_left = np.asarray(self.right_R_left, dtype=float).reshape(3, 3)
        self.right_t_left_m = np.asarray(self.right_t_left_m, dtype=float).ravel()
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.right_t_left_m))

    @property
    def right_T_left(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.right_R_left
        T[:3, 3] = self.right_t_left_m
        return T

    def scaled(self, factor: float) -> "StereoCalibration":
        """The calibration of images resized by `factor` (e.g. 0.5 for features at half resolution)."""
        S = np.diag([factor, factor, 1.0])

        def scale_K(K: np.ndarray) -> np.ndarray:
            # Pixel centres: u' + 0.5 = factor (u + 0.5)
            K2 = S @ K
            K2[0, 2] = factor * (K[0, 2] + 0.5) - 0.5
            K2[1, 2] = factor * (K[1, 2] + 0.5) - 0.5
            return K2

        w, h = self.image_size
        return StereoCalibration((round(w * factor), round(h * factor)), scale_K(self.K_left), self.dist_left.copy(),
                                 scale_K(self.K_right), self.dist_right.copy(), self.right_R_left.copy(),
                                 self.right_t_left_m.copy())
