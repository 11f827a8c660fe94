"""Trajectory metrics against truth: ATE (unaligned and rigidly aligned), RPE per distance, NEES share, crossovers.

Exact definitions (docs/navigation.md repeats them):
* ATE: RMS of the position error |p_est - p_true| over matched poses (matched by stamp, within 1 ms). "Unaligned"
  uses the shared georeferenced frame; "aligned" first applies the rigid SE(3) (Umeyama without scale) that best
  fits the estimate to the truth.
* RPE per D metres: for each pose i, the first pose j after it with D m of true travel between them; the error is
  |t(est_i^-1 est_j) - t(true_i^-1 true_j)|; reported as RMS (m) and as % of D.
* 2-sigma share (NEES): the error e (world, 3-D position) of each pose against its position covariance Sigma (the
  translation block of the pose covariance rotated to world axes). A pose is inside its "2-sigma ellipsoid" if
  e^T Sigma^-1 e <= chi2_3^-1(0.9545) = 8.03, the ellipsoid that holds the same probability as +-2 sigma in 1-D.
  For a consistent estimator about 95 % of poses are inside. We also report the share with Mahalanobis distance
  <= 2 (expected 74 % in 3-D) and the mean NEES (expected 3).
* Crossovers: pairs of poses more than `min_dt_s` apart in time whose true positions are within `radius_m`
  horizontally; the misclosure is |(p_est_i - p_est_j) - (p_true_i - p_true_j)|.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2 as chi2_dist

from core.trajectory import Trajectory

TWO_SIGMA_P = 0.9544997361036416


def match(est: Trajectory, truth: Trajectory, tol_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ie, it) of poses with equal stamps (within tol_s)."""
    k = np.clip(np.searchsorted(truth.stamp_s, est.stamp_s), 1, max(1, len(truth) - 1))
    k0 = np.clip(k - 1, 0, len(truth) - 1)
    k = np.clip(k, 0, len(truth) - 1)
    near = np.where(np.abs(truth.stamp_s[k] - est.stamp_s) < np.abs(truth.stamp_s[k0] - est.stamp_s), k, k0)
    ok = np.abs(truth.stamp_s[near] - est.stamp_s) <= tol_s
    return np.flatnonzero(ok), near[ok]


def umeyama_rigid(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4x4 rigid transform T (no scale) minimising sum |T src - dst|^2 (Umeyama 1991)."""
    ms, md = src.mean(0), dst.mean(0)
    C = (dst - md).T @ (src - ms) / len(src)
    U, _, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, md - R @ ms
    return T


def position_errors(est: Trajectory, truth: Trajectory, align: bool = False) -> np.ndarray:
    ie, it = match(est, truth)
    if len(ie) < 3:
        raise ValueError(f"only {len(ie)} poses match the truth by stamp")
    p, q = est.positions_xyz[ie], truth.positions_xyz[it]
    if align:
        T = umeyama_rigid(p, q)
        p = p @ T[:3, :3].T + T[:3, 3]
    return p - q


def ate_m(est: Trajectory, truth: Trajectory, align: bool = False) -> float:
    e = position_errors(est, truth, align)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def rpe(est: Trajectory, truth: Trajectory, distance_m: float = 10.0) -> dict[str, float]:
    ie, it = match(est, truth)
    P, Q = est.world_T_x[ie], truth.world_T_x[it]
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1))])
    j = np.searchsorted(travel, travel + distance_m)
    ok = j < len(travel)
    if not ok.any():
        return {"rpe_rms_m": float("nan"), "rpe_percent": float("nan"), "n": 0}
    i, j = np.flatnonzero(ok), j[ok]
    def rel(T, a, b):
        Ra = T[a, :3, :3]
        return np.einsum("nji,nj->ni", Ra, T[b, :3, 3] - T[a, :3, 3])
    err = np.linalg.norm(rel(P, i, j) - rel(Q, i, j), axis=1)
    r = float(np.sqrt(np.mean(err ** 2)))
    return {"rpe_rms_m": r, "rpe_percent": 100 * r / distance_m, "n": int(len(i))}


def position_covariance_world(traj: Trajectory) -> np.ndarray:
    """(N, 3, 3) position covariances in world axes (the Pose3 tangent's translation is in the pose's own frame)."""
    if traj.covariance is None:
        raise ValueError("trajectory has no covariances")
    R = traj.rotations
    return R @ traj.covariance[:, 3:, 3:] @ np.swapaxes(R, 1, 2)


def nees(est: Trajectory, truth: Trajectory) -> dict[str, float]:
    ie, it = match(est, truth)
    e = est.positions_xyz[ie] - truth.positions_xyz[it]
    S = position_covariance_world(est)[ie]
    d2 = np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0])
    thr = chi2_dist.ppf(TWO_SIGMA_P, 3)
    return {"inside_2sigma_share": float(np.mean(d2 <= thr)), "mahalanobis_le_2_share": float(np.mean(d2 <= 4.0)),
            "mean_nees": float(np.mean(d2)), "threshold_chi2": float(thr), "n": int(len(d2))}


def crossovers(est: Trajectory, truth: Trajectory, radius_m: float = 1.0, min_dt_s: float = 30.0,
               max_pairs: int = 20000) -> dict[str, float]:
    from scipy.spatial import cKDTree

    ie, it = match(est, truth)
    p, q = est.positions_xyz[ie], truth.positions_xyz[it]
    t = est.stamp_s[ie]
    pairs = cKDTree(q[:, :2]).query_pairs(radius_m, output_type="ndarray")
    if len(pairs):
        pairs = pairs[np.abs(t[pairs[:, 0]] - t[pairs[:, 1]]) > min_dt_s]
    if len(pairs) == 0:
        return {"n": 0, "misclosure_rms_m": float("nan"), "misclosure_max_m": float("nan")}
    if len(pairs) > max_pairs:
        pairs = pairs[np.random.default_rng(0).choice(len(pairs), max_pairs, replace=False)]
    a, b = pairs[:, 0], pairs[:, 1]
    m = np.linalg.norm((p[a] - p[b]) - (q[a] - q[b]), axis=1)
    return {"n": int(len(pairs)), "misclosure_rms_m": float(np.sqrt(np.mean(m ** 2))),
            "misclosure_max_m": float(m.max())}


def summary(est: Trajectory, truth: Trajectory, rpe_distance_m: float = 10.0, crossover_radius_m: float = 1.0
            ) -> dict[str, float]:
    """All metrics of one solution as a flat dict (for tables and reports)."""
    out = {"ate_unaligned_m": ate_m(est, truth), "ate_aligned_m": ate_m(est, truth, align=True)}
    out.update({k: v for k, v in rpe(est, truth, rpe_distance_m).items() if k != "n"})
    if est.covariance is not None:
        n = nees(est, truth)
        out.update({"inside_2sigma_share": n["inside_2sigma_share"], "mean_nees": n["mean_nees"]})
    c = crossovers(est, truth, crossover_radius_m)
    out.update({"crossovers": c["n"], "crossover_misclosure_rms_m": c["misclosure_rms_m"]})
    return out
