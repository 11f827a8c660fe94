"""Triangulation of rectified stereo matches, with a per-point covariance from the pixel (disparity) uncertainty."""

from __future__ import annotations

import numpy as np

from stereo.rectify import Rectification


def triangulate_rectified(uv_rect_left: np.ndarray, uv_rect_right: np.ndarray, rect: Rectification,
                          sigma_px: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """3D points and covariances in the ORIGINAL left camera frame.

    With d = u_l - u_r: Z = f B / d, X = (u_l - cx) Z / f, Y = (v - cy) Z / f (rectified frame), then X_left =
    R1^T X_rect. Measurement (u_l, v, u_r) with independent noise sigma_px each (v is the mean of both rows, so its
    variance is halved); the covariance is J diag(s^2) J^T propagated to first order.

    Returns:
        points_cam_m (N, 3), points_cov_m2 (N, 3, 3); rows with d <= 0 are NaN.
    """
    uvl = np.asarray(uv_rect_left, dtype=np.float64).reshape(-1, 2)
    uvr = np.asarray(uv_rect_right, dtype=np.float64).reshape(-1, 2)
    f, cx, cy, B = rect.f_px, rect.cx_px, rect.cy_px, rect.baseline_m
    ul, ur = uvl[:, 0], uvr[:, 0]
    v = 0.5 * (uvl[:, 1] + uvr[:, 1])
    d = ul - ur
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = np.where(d > 0, f * B / d, np.nan)
    X = (ul - cx) * Z / f
    Y = (v - cy) * Z / f
    P_rect = np.column_stack([X, Y, Z])
    # Jacobian of (X, Y, Z) wrt (u_l, v, u_r)
    n = len(d)
    J = np.zeros((n, 3, 3))
    dZ_dul = -Z / d
    dZ_dur = Z / d
    J[:, 2, 0] = dZ_dul
    J[:, 2, 2] = dZ_dur
    J[:, 0, 0] = Z / f + (ul - cx) / f * dZ_dul
    J[:, 0, 2] = (ul - cx) / f * dZ_dur
    J[:, 1, 0] = (v - cy) / f * dZ_dul
    J[:, 1, 1] = Z / f
    J[:, 1, 2] = (v - cy) / f * dZ_dur
    S = np.diag([sigma_px ** 2, 0.5 * sigma_px ** 2, sigma_px ** 2])
    cov_rect = J @ S @ np.swapaxes(J, 1, 2)
    R = rect.R1.T  # rect -> original left
    points = P_rect @ R.T
    cov = R[None] @ cov_rect @ R.T[None]
    return points, cov
