"""The simulated Sirius stereo camera: a calibration like the real one, scaled to the image size being made."""

from __future__ import annotations

import math

import numpy as np

from core.frames import rpy_to_matrix
from simulation.config import CameraConfig
from core.camera import StereoCalibration

SIRIUS_SIZE = (1360, 1024)


def sirius_calibration(cfg: CameraConfig) -> StereoCalibration:
    """Left/right calibration at cfg.width_px x cfg.height_px (the 1360 x 1024 calibration scaled, FOV kept)."""
    w, h = SIRIUS_SIZE
    f = cfg.focal_px
    K_left = np.array([[f, 0, (w - 1) / 2 + 3.2], [0, f * 1.0004, (h - 1) / 2 - 2.1], [0, 0, 1]])
    K_right = np.array([[f * 1.0015, 0, (w - 1) / 2 - 2.4], [0, f * 1.0011, (h - 1) / 2 + 1.7], [0, 0, 1]])
    R = rpy_to_matrix(*np.deg2rad(cfg.right_rpy_deg))
    # The right camera centre sits baseline_m to the left camera's +x (image right, starboard), plus a little.
    centre_right_in_left = np.array([cfg.baseline_m, 0.0006, -0.0008])
    t = -R @ centre_right_in_left
    full = StereoCalibration((w, h), K_left, np.array(cfg.distortion_left), K_right, np.array(cfg.distortion_right),
                             R, t)
    factor = cfg.width_px / w
    if abs(cfg.height_px - round(h * factor)) > 1:
        raise ValueError(f"camera {cfg.width_px}x{cfg.height_px} does not have the Sirius aspect ratio {w}:{h}")
    return full if factor == 1 else full.scaled(factor)


def field_of_view_rad(cfg: CameraConfig) -> tuple[float, float]:
    """(horizontal, vertical) field of view of the undistorted pinhole."""
    w, h = SIRIUS_SIZE
    return 2 * math.atan(w / 2 / cfg.focal_px), 2 * math.atan(h / 2 / cfg.focal_px)
