"""A synthetic stereo survey without images, for tests and benchmarks of loops and bundle adjustment.

Landmarks with SIFT-like random descriptors lie on a gently rolling seafloor; a down-looking stereo rig flies a
lawnmower pattern (plus a cross leg) over it. Each pair sees the landmarks in its footprint with pixel noise on
(u_left, v, u_right) in an ideal rectified rig, triangulated with stereo.triangulation exactly as real pairs are.
Dead reckoning drifts with a heading bias and a speed scale error, like DVL + compass navigation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.frames import BODY_R_CAM_DOWN, make_pose, rot_z
from core.trajectory import Trajectory
from core.camera import StereoCalibration
from stereo.pair import StereoPoints
from stereo.rectify import Rectification, rectify
from stereo.triangulation import triangulate_rectified


@dataclass
class SyntheticSurvey:
    truth: Trajectory  # world_T_cam
    dead_reckoning: Trajectory  # world_T_cam with covariances
    pairs: list[StereoPoints]
    landmark_ids: list[np.ndarray]  # per pair, the landmark index of each point
    landmarks_world: np.ndarray  # (M, 3)
    rect: Rectification
    altitude_m: float
    half_size_m: float
    odometry_sigmas: np.ndarray  # (6,) per step: rot rad, trans m (the stub pose graph's between-factor noise)


def ideal_rig(width_px: int = 680, height_px: int = 512, hfov_deg: float = 42.0, baseline_m: float = 0.12
              ) -> StereoCalibration:
    f = (width_px / 2) / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (width_px - 1) / 2], [0, f, (height_px - 1) / 2], [0, 0, 1]])
    return StereoCalibration((width_px, height_px), K, np.zeros(5), K, np.zeros(5), np.eye(3), [-baseline_m, 0, 0])


def lawnmower(n_legs: int = 4, leg_m: float = 8.0, spacing_m: float = 1.0, step_m: float = 0.3,
              cross: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) north-east positions and (N,) headings of a lawnmower with an optional cross leg over all legs."""
    pts, hdg = [], []
    for k in range(n_legs):
        e = k * spacing_m
        n = np.arange(0, leg_m + 1e-9, step_m)
        if k % 2:
            n = n[::-1]
        pts.append(np.column_stack([n, np.full(len(n), e)]))
        hdg.append(np.full(len(n), 0.0 if k % 2 == 0 else np.pi))
    if cross:
        e = np.arange((n_legs - 1) * spacing_m, -1e-9, -step_m)
        n = np.full(len(e), leg_m / 2)
        pts.append(np.column_stack([n, e]))
        hdg.append(np.full(len(e), -np.pi / 2))
    return np.vstack(pts), np.concatenate(hdg)


def make_survey(seed: int = 0, n_legs: int = 4, leg_m: float = 8.0, spacing_m: float = 1.0, step_m: float = 0.3,
                altitude_m: float = 2.0, density_per_m2: float = 250.0, sigma_px: float = 0.3,
                heading_bias_deg: float = 2.0, speed_scale: float = 1.01, cross: bool = True) -> SyntheticSurvey:
    rng = np.random.default_rng(seed)
    calib = ideal_rig()
    rect = rectify(calib)
    f, cx, cy, B = rect.f_px, rect.cx_px, rect.cy_px, rect.baseline_m
    w, h = calib.image_size
    ne, hdg = lawnmower(n_legs, leg_m, spacing_m, step_m, cross)
    n = len(ne)
    truth_T = np.zeros((n, 4, 4))
    for k in range(n):
        # small roll/pitch wobble so the poses are not degenerate
        R = rot_z(hdg[k]) @ BODY_R_CAM_DOWN
        truth_T[k] = make_pose(R, [ne[k, 0], ne[k, 1], 0.05 * np.sin(0.3 * k)])
    lo, hi = ne.min(0) - 2.5, ne.max(0) + 2.5
    area = np.prod(hi - lo)
    m = int(density_per_m2 * area)
    L = np.column_stack([rng.uniform(lo[0], hi[0], m), rng.uniform(lo[1], hi[1], m), np.zeros(m)])
    L[:, 2] = altitude_m + 0.15 * np.sin(L[:, 0] * 1.3) * np.cos(L[:, 1] * 0.9) + 0.02 * rng.normal(size=m)
    desc = rng.normal(size=(m, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True) / 300.0
    pairs, ids = [], []
    for k in range(n):
        Tc = truth_T[k]
        Pc = (L - Tc[:3, 3]) @ Tc[:3, :3]
        z = Pc[:, 2]
        u = f * Pc[:, 0] / z + cx
        v = f * Pc[:, 1] / z + cy
        ur = u - f * B / z
        vis = np.nonzero((z > 0.3) & (u > 5) & (u < w - 5) & (v > 5) & (v < h - 5) & (ur > 5))[0]
        # each landmark is detected in a given view with probability 0.8
        vis = vis[rng.random(len(vis)) < 0.8]
        noise = rng.normal(scale=sigma_px, size=(len(vis), 3))
        uvl = np.column_stack([u[vis] + noise[:, 0], v[vis] + noise[:, 1]])
        uvr = np.column_stack([ur[vis] + noise[:, 2], v[vis] + noise[:, 1]])
        P, C = triangulate_rectified(uvl, uvr, rect, sigma_px)
        d = desc[vis] + rng.normal(scale=0.1 * 300 / np.sqrt(128), size=(len(vis), 128)).astype(np.float32)
        pairs.append(StereoPoints(P, C, uvl, d, float(k), 1.0, uvl, uvr, len(vis), len(vis)))
        ids.append(vis)
    stamps = np.arange(n, dtype=float)
    truth = Trajectory(stamps, truth_T)
    # dead reckoning: integrate true steps with a heading bias and a speed scale, per-step noise
    bias = np.radians(heading_bias_deg)
    sig_step = np.array([np.radians(0.05), np.radians(0.05), np.radians(0.1), 0.003, 0.003, 0.002])
    dr = np.zeros_like(truth_T)
    dr[0] = truth_T[0]
    cov = np.zeros((n, 6, 6))
    cov[0] = np.diag([1e-8] * 3 + [1e-6] * 3)
    for k in range(1, n):
        step = np.linalg.inv(truth_T[k - 1]) @ truth_T[k]
        step = step.copy()
        step[:3, 3] *= speed_scale
        step[:3, 3] += rng.normal(scale=sig_step[3:])
        # heading bias rotates the world-frame displacement
        d_world = truth_T[k - 1][:3, :3] @ step[:3, 3]
        d_world = rot_z(bias) @ d_world
        Rk = rot_z(bias) @ truth_T[k][:3, :3]
        dr[k] = make_pose(Rk, dr[k - 1][:3, 3] + d_world)
        cov[k] = cov[k - 1] + np.diag((sig_step * 3) ** 2) + np.diag([0, 0, (bias * 0.5) ** 2 / n, 0, 0, 0])
    # position uncertainty grows along the track (own frame ~ world up to rotation; isotropic in x, y)
    dead = Trajectory(stamps, dr, cov)
    half = altitude_m * np.tan(np.radians(34.0) / 2)
    return SyntheticSurvey(truth, dead, pairs, ids, L, rect, altitude_m, half, sig_step * 3)


def pose_graph_solver(dead_reckoning: Trajectory, odometry_sigmas: np.ndarray, prior_sigmas: np.ndarray | None = None):
    """The small GTSAM pose graph standing in for the navigation graph (stereo.loops.odometry_pose_graph)."""
    from stereo.loops import odometry_pose_graph

    return odometry_pose_graph(dead_reckoning, odometry_sigmas, prior_sigmas)
