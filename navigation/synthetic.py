"""Synthetic loop closures from a true camera trajectory, for tests and benchmarks (no images needed)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from core.frames import invert_pose
from core.measurements import RelativePoseConstraint
from core.trajectory import Trajectory


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Pose3 Expmap of xi = [omega, v] (GTSAM order)."""
    import gtsam

    return gtsam.Pose3.Expmap(np.asarray(xi, float)).matrix()


def synthetic_loop_closures(truth_cam: Trajectory, n: int, rng: np.random.Generator, radius_m: float = 1.0,
                            min_index_gap: int = 30, sigma_rot_deg: float = 0.3, sigma_trans_m: float = 0.02,
                            wrong_fraction: float = 0.1, wrong_trans_m: tuple[float, float] = (1.0, 4.0),
                            wrong_rot_deg: tuple[float, float] = (5.0, 30.0)
                            ) -> tuple[list[RelativePoseConstraint], np.ndarray]:
    """Closures between camera poses within radius_m (horizontally) and min_index_gap apart in the sequence.

    Each is the true cam_i_T_cam_j perturbed by noise drawn from its covariance (camera-j tangent); a fraction
    `wrong_fraction` is replaced by wrong ones (an extra error of 1-4 m and 5-30 deg). Returns (closures, is_wrong).
    """
    p = truth_cam.positions_xyz
    pairs = cKDTree(p[:, :2]).query_pairs(radius_m, output_type="ndarray")
    pairs = pairs[np.abs(pairs[:, 1] - pairs[:, 0]) >= min_index_gap] if len(pairs) else pairs
    if len(pairs) == 0:
        return [], np.zeros(0, bool)
    pick = rng.choice(len(pairs), size=min(n, len(pairs)), replace=False)
    pairs = pairs[np.sort(pick)]
    cov = np.diag([np.deg2rad(sigma_rot_deg) ** 2] * 3 + [sigma_trans_m ** 2] * 3)
    L = np.linalg.cholesky(cov)
    wrong = np.zeros(len(pairs), bool)
    wrong[rng.choice(len(pairs), size=int(round(wrong_fraction * len(pairs))), replace=False)] = True
    out = []
    for (i, j), bad in zip(pairs, wrong):
        T = invert_pose(truth_cam.world_T_x[i]) @ truth_cam.world_T_x[j]
        T = T @ exp_se3(L @ rng.standard_normal(6))
        if bad:
            d = rng.standard_normal(3)
            d[2] *= 0.2
            d *= rng.uniform(*wrong_trans_m) / np.linalg.norm(d)
            E = np.eye(4)
            E[:3, :3] = Rotation.from_rotvec(rng.standard_normal(3) / np.sqrt(3) *
                                             np.deg2rad(rng.uniform(*wrong_rot_deg))).as_matrix()
            E[:3, 3] = d
            T = T @ E
        out.append(RelativePoseConstraint(int(i), int(j), T, cov.copy(), source="synthetic", n_inliers=100))
    return out, wrong
