"""6-DOF relative pose between two stereo pairs from their triangulated SIFT points (3D-3D), as in Mahon et al. 2008.

1. Match the SIFT descriptors of the two left images (ratio + mutual checks): a 1/4 sample of pair i's first
   (unrelated pairs end there); when the sample's matches agree on a pose (RANSAC), the full matching compares only
   the points that this pose brings close together (`guided_matches`), else all against all.
2. RANSAC over 3-point Kabsch hypotheses; a correspondence is an inlier when its residual is within
   `ransac_threshold_sigma` of its (isotropic upper-bound) point uncertainty.
3. Refine with a redescending (Geman-McClure) M-estimator on the Mahalanobis residuals
   r_k = p_i,k - (R p_j,k + t), information (C_i,k + R C_j,k R^T)^-1, by iteratively reweighted Gauss-Newton.
4. The covariance is the inverse Gauss-Newton information of the inliers, in GTSAM Pose3 tangent order (rotation
   rad, then translation m) for the right perturbation cam_i_T_cam_j Exp(xi), inflated by the residual chi2/dof
   when above 1.
5. Checks, each with a reason: enough matches / inliers / inlier ratio, spatial spread of the inliers, residual RMS,
   and (optionally) agreement with the navigation's prediction.
Also a monocular variant for image sequences without stereo: the image-plane motion from a homography.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from stereo.config import RelativePoseConfig
from stereo.matching import match_descriptors
from stereo.pair import StereoPoints

logger = logging.getLogger(__name__)


@dataclass
class RelativePoseResult:
    i: int
    j: int
    cam_i_T_cam_j: np.ndarray  # (4, 4); identity when no estimate was possible
    covariance: np.ndarray  # (6, 6) GTSAM Pose3 tangent order, camera j frame
    accepted: bool
    reason: str  # "ok" or why it was rejected
    n_matches: int = 0
    n_inliers: int = 0
    rms_sigma: float = float("nan")  # Mahalanobis RMS of the inlier residuals per coordinate (~1 when consistent)
    inliers_i: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # indices into pair i's points
    inliers_j: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    time_s: float = 0.0


def skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    v = np.atleast_2d(v)
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def so3_exp(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = skew(w)[0]
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * w
    if np.pi - th < 1e-6:
        # near pi: axis from the symmetric part
        A = (R + np.eye(3)) / 2
        axis = np.sqrt(np.maximum(np.diag(A), 0))
        k = int(np.argmax(axis))
        axis = A[k] / max(axis[k], 1e-12)
        return th * axis / np.linalg.norm(axis)
    return th / (2 * np.sin(th)) * w


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg) of T_est against T_ref."""
    E = np.linalg.inv(T_ref) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.linalg.norm(so3_log(E[:3, :3]))))


def pose_log(T: np.ndarray) -> np.ndarray:
    """First-order tangent (rotation, translation) of a small pose, as used for Mahalanobis tests."""
    return np.concatenate([so3_log(T[:3, :3]), T[:3, 3]])


def kabsch(P_j: np.ndarray, P_i: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum w |P_i - (R P_j + t)|^2."""
    w = np.ones(len(P_j)) if w is None else w
    ws = w.sum()
    ci = (w[:, None] * P_i).sum(0) / ws
    cj = (w[:, None] * P_j).sum(0) / ws
    H = ((P_j - cj) * w[:, None]).T @ (P_i - ci)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, ci - R @ cj


def _ransac(P_i: np.ndarray, P_j: np.ndarray, s2: np.ndarray, cfg: RelativePoseConfig,
            rng: np.random.Generator) -> np.ndarray:
    n = len(P_i)
    thr2 = np.maximum(cfg.ransac_threshold_sigma ** 2 * s2, cfg.ransac_threshold_floor_m ** 2)
    best = np.zeros(n, bool)
    best_n = 0
    it, max_it = 0, cfg.ransac_iterations
    while it < max_it:
        it += 1
        idx = rng.choice(n, 3, replace=False)
        a, b, c = P_j[idx]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-6:
            continue
        R, t = kabsch(P_j[idx], P_i[idx])
        r = P_i - P_j @ R.T - t
        inl = (r * r).sum(1) < thr2
        k = int(inl.sum())
        if k > best_n:
            best, best_n = inl, k
            eps = 1 - k / n
            # adaptive stop: 99.9% confidence of one all-inlier sample
            need = np.log(1e-3) / np.log(max(1 - (1 - eps) ** 3, 1e-12))
            max_it = min(cfg.ransac_iterations, max(int(np.ceil(need)), 20))
    return best


def _inv_sym3(C: np.ndarray) -> np.ndarray:
    """Inverses of symmetric 3x3 matrices (N, 3, 3) by their adjugates: vectorised over the stack, where
    np.linalg.inv pays a LAPACK call per matrix."""
    a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 0, 2]
    d, e, f = C[:, 1, 1], C[:, 1, 2], C[:, 2, 2]
    A, B, Cc = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * Cc
    return np.stack([A, B, Cc, B, D, E, Cc, E, F], axis=1).reshape(-1, 3, 3) / det[:, None, None]


def _residuals(P_i, C_i, P_j, C_j, R, t):
    """Residuals r (N, 3) of P_i ~ R P_j + t, their information W (N, 3, 3), squared Mahalanobis norms m2 and the
    Jacobian J (N, 3, 6) of r with respect to the right perturbation (rotation, translation) of (R, t)."""
    W = _inv_sym3(C_i + R[None] @ C_j @ R.T[None])
    r = P_i - P_j @ R.T - t
    Wr = np.einsum("nij,nj->ni", W, r)
    m2 = np.einsum("ni,ni->n", r, Wr)
    J = np.concatenate([R[None] @ skew(P_j), np.broadcast_to(-R, (len(P_j), 3, 3))], axis=2)
    return r, W, Wr, m2, J


def _refine(P_i, C_i, P_j, C_j, R, t, cfg: RelativePoseConfig):
    """IRLS Gauss-Newton with Geman-McClure weights on Mahalanobis residuals; returns R, t, m2, info (unit weights)."""
    c2 = cfg.huber_sigma ** 2
    for _ in range(cfg.refine_iterations):
        r, W, Wr, m2, J = _residuals(P_i, C_i, P_j, C_j, R, t)
        w = 1.0 / (1.0 + m2 / c2) ** 2
        wJ = J * w[:, None, None]
        # sums over the points and the residual's rows, as single BLAS products
        H = np.tensordot(wJ, W @ J, axes=([0, 1], [0, 1]))
        g = np.tensordot(wJ, Wr, axes=([0, 1], [0, 1]))
        try:
            xi = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        # T <- T Exp(xi) (first order in the translation, exact rotation)
        t = t + R @ xi[3:]
        R = R @ so3_exp(xi[:3])
        if np.linalg.norm(xi) < 1e-10:
            break
    _, W, _, m2, J = _residuals(P_i, C_i, P_j, C_j, R, t)
    return R, t, m2, J, W


def _sample_pose(sp_i: StereoPoints, sp_j: StereoPoints, ia: np.ndarray, ib: np.ndarray, cfg: RelativePoseConfig,
                 i: int, j: int) -> np.ndarray | None:
    """cam_i_T_cam_j from a sample's matches by RANSAC + Kabsch, None when too few of them agree."""
    P_i, P_j = sp_i.points_cam_m[ia], sp_j.points_cam_m[ib]
    s2 = np.trace(sp_i.points_cov_m2[ia], axis1=1, axis2=2) + np.trace(sp_j.points_cov_m2[ib], axis1=1, axis2=2)
    # fewer iterations than the main RANSAC: a sample that needs more has too few inliers to guide anything
    inl = _ransac(P_i, P_j, s2, replace(cfg, ransac_iterations=min(cfg.ransac_iterations, 100)),
                  np.random.default_rng(cfg.seed + 7919 * i + j + 1))
    if inl.sum() < max(8, cfg.min_inliers // 2):
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = kabsch(P_j[inl], P_i[inl])
    return T


def _direction_var(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Largest variance (rad^2) of each point's direction (x/z, y/z) under its covariance. Stereo depth noise runs
    along the ray of the camera that triangulated the point, so from that camera it is small; from another camera
    |t| away it is about (|t| sigma_z / Z^2)^2."""
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    J = np.zeros((len(P), 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0 / z
    J[:, 0, 2], J[:, 1, 2] = -x / z ** 2, -y / z ** 2
    S = J @ C @ np.swapaxes(J, 1, 2)
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    return 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b ** 2)


def guided_matches(sp_i: StereoPoints, sp_j: StereoPoints, i_T_j: np.ndarray, gate_sigma: float,
                   floor_rad: float = 0.002, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Ratio + mutual descriptor matches between the points of pairs i and j that the motion i_T_j brings within
    gate_sigma of each other, as directions from pair i's camera (uncertainty: both points' covariances, and
    floor_rad for the keypoints and the motion)."""
    from scipy.spatial import cKDTree

    from stereo.matching import match_candidates

    R, t = i_T_j[:3, :3], i_T_j[:3, 3]
    P_i = sp_i.points_cam_m
    Q = sp_j.points_cam_m @ R.T + t
    fi, fq = np.flatnonzero(P_i[:, 2] > 1e-3), np.flatnonzero(Q[:, 2] > 1e-3)
    if len(fi) == 0 or len(fq) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    var_q = _direction_var(Q[fq], R[None] @ sp_j.points_cov_m2[fq] @ R.T[None])
    # one radius per query point: its own variance, and that of pair i's points (95th percentile: a few odd
    # covariances must not widen every search)
    var_i = float(np.percentile(_direction_var(P_i[fi], sp_i.points_cov_m2[fi]), 95))
    radius = gate_sigma * np.sqrt(var_q + var_i + floor_rad ** 2)
    near = cKDTree(P_i[fi, :2] / P_i[fi, 2:3]).query_ball_point(Q[fq, :2] / Q[fq, 2:3], radius)
    counts = np.fromiter((len(c) for c in near), np.int64, len(near))
    if counts.sum() == 0:
        return np.zeros(0, int), np.zeros(0, int)
    cand_i = fi[np.concatenate([np.asarray(c, np.int64) for c in near if c])]
    cand_j = np.repeat(fq, counts)
    return match_candidates(sp_i.descriptors, sp_j.descriptors, cand_i, cand_j, ratio, True)


def relative_pose(sp_i: StereoPoints, sp_j: StereoPoints, cfg: RelativePoseConfig = RelativePoseConfig(),
                  i: int = 0, j: int = 1, prior_T: np.ndarray | None = None, prior_cov: np.ndarray | None = None,
                  prior_gate_sigma: float = 5.0) -> RelativePoseResult:
    """Estimate cam_i_T_cam_j from the stereo points of pairs i and j; never raises for bad data (reason instead)."""
    t0 = time.perf_counter()

    def reject(reason: str, **kw) -> RelativePoseResult:
        return RelativePoseResult(i, j, np.eye(4), np.eye(6), False, reason, time_s=time.perf_counter() - t0, **kw)

    if len(sp_i) < 3 or len(sp_j) < 3:
        return reject(f"too few stereo points ({len(sp_i)}, {len(sp_j)})")
    step = cfg.prefilter_step
    ia = None
    if step > 1 and len(sp_i) >= 50 * step:
        # Most proposed pairs do not overlap (survey preset: 85 % end here, demo 29 %): a 1-in-step sample of pair
        # i's descriptors against all of pair j's finds about 1/step of the matches (the ratio test is unchanged,
        # the mutual check looser) and rejects those pairs at 1/step of the matching cost.
        ia0, ib0, _ = match_descriptors(sp_i.descriptors[::step], sp_j.descriptors, cfg.ratio, True)
        if len(ia0) < cfg.prefilter_min_matches:
            return reject(f"too few matches ({len(ia0)} in a 1/{step} sample < {cfg.prefilter_min_matches})",
                          n_matches=len(ia0))
        guide = _sample_pose(sp_i, sp_j, ia0 * step, ib0, cfg, i, j) if cfg.guide_sigma > 0 else None
        if guide is not None:
            ia, ib = guided_matches(sp_i, sp_j, guide, cfg.guide_sigma, cfg.guide_floor_rad, cfg.ratio)
    if ia is None:
        ia, ib, _ = match_descriptors(sp_i.descriptors, sp_j.descriptors, cfg.ratio, True)
    n = len(ia)
    if n < max(cfg.min_inliers, 3):
        return reject(f"too few matches ({n} < {cfg.min_inliers})", n_matches=n)
    P_i, C_i = sp_i.points_cam_m[ia], sp_i.points_cov_m2[ia]
    P_j, C_j = sp_j.points_cam_m[ib], sp_j.points_cov_m2[ib]
    # isotropic upper bound of the residual variance (largest eigenvalue ~ depth variance) for RANSAC
    s2 = np.trace(C_i, axis1=1, axis2=2) + np.trace(C_j, axis1=1, axis2=2)
    rng = np.random.default_rng(cfg.seed + 7919 * i + j)
    inl = _ransac(P_i, P_j, s2, cfg, rng)
    if inl.sum() < cfg.min_inliers:
        return reject(f"too few RANSAC inliers ({int(inl.sum())} of {n} matches)", n_matches=n,
                      n_inliers=int(inl.sum()))
    R, t = kabsch(P_j[inl], P_i[inl])
    # refine on the RANSAC inliers, then re-select inliers on all matches with the Mahalanobis test, refine again
    for _ in range(2):
        R, t, _, _, _ = _refine(P_i[inl], C_i[inl], P_j[inl], C_j[inl], R, t, cfg)
        m2_all = _residuals(P_i, C_i, P_j, C_j, R, t)[3]
        inl = m2_all < cfg.ransac_threshold_sigma ** 2
        if inl.sum() < cfg.min_inliers:
            break
    k = int(inl.sum())
    inliers_i, inliers_j = ia[inl], ib[inl]
    if k < cfg.min_inliers:
        return reject(f"too few inliers after refinement ({k} of {n})", n_matches=n, n_inliers=k)
    if k < cfg.min_inlier_ratio * n:
        return reject(f"inlier ratio {k / n:.2f} < {cfg.min_inlier_ratio}", n_matches=n, n_inliers=k)
    _, W, _, m2, J = _residuals(P_i[inl], C_i[inl], P_j[inl], C_j[inl], R, t)
    H = np.tensordot(J, W @ J, axes=([0, 1], [0, 1]))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    rms = float(np.sqrt(m2.mean() / 3.0))  # per coordinate: ~1 when the point covariances are right
    chi2_dof = float(m2.sum() / max(3 * k - 6, 1))
    try:
        cov = np.linalg.inv(H) * max(1.0, chi2_dof)
    except np.linalg.LinAlgError:
        return reject("singular information matrix", n_matches=n, n_inliers=k)
    cov = 0.5 * (cov + cov.T)
    # floor for what the point covariances do not model (calibration, rolling texture, time sync)
    cov += np.diag([np.radians(cfg.min_sigma_rot_deg) ** 2] * 3 + [cfg.min_sigma_m ** 2] * 3)
    res = RelativePoseResult(i, j, T, cov, True, "ok", n, k, rms, inliers_i, inliers_j)
    spread = np.linalg.svd(P_j[inl] - P_j[inl].mean(0), compute_uv=False) / np.sqrt(k)
    if spread[1] < cfg.min_spread_m:
        res.accepted, res.reason = False, f"degenerate inliers: spread {spread[1]:.3f} m < {cfg.min_spread_m} m"
    elif rms > cfg.max_rms_sigma:
        res.accepted, res.reason = False, f"residual RMS {rms:.2f} sigma > {cfg.max_rms_sigma}"
    elif not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov).min() <= 0:
        res.accepted, res.reason = False, "covariance not positive definite"
    elif np.degrees(np.sqrt(np.linalg.eigvalsh(cov[:3, :3]).max())) > cfg.max_rotation_sigma_deg:
        res.accepted, res.reason = False, (f"weak geometry: rotation sigma "
                                           f"{np.degrees(np.sqrt(np.linalg.eigvalsh(cov[:3, :3]).max())):.2f} deg > "
                                           f"{cfg.max_rotation_sigma_deg} deg")
    elif np.sqrt(np.linalg.eigvalsh(cov[3:, 3:]).max()) > cfg.max_translation_sigma_m:
        res.accepted, res.reason = False, (f"weak geometry: translation sigma "
                                           f"{np.sqrt(np.linalg.eigvalsh(cov[3:, 3:]).max()):.3f} m > "
                                           f"{cfg.max_translation_sigma_m} m")
    elif prior_T is not None:
        e = pose_log(np.linalg.inv(prior_T) @ T)
        S = (prior_cov if prior_cov is not None else np.zeros((6, 6))) + cov
        d = float(np.sqrt(e @ np.linalg.solve(S, e)))
        if d > prior_gate_sigma:
            res.accepted, res.reason = False, f"disagrees with navigation: {d:.1f} sigma > {prior_gate_sigma}"
    res.time_s = time.perf_counter() - t0
    return res


def homography_motion(uv_i: np.ndarray, desc_i: np.ndarray, uv_j: np.ndarray, desc_j: np.ndarray,
                      image_size: tuple[int, int], ratio: float = 0.8, threshold_px: float = 2.0
                      ) -> tuple[np.ndarray | None, np.ndarray, int]:
    """Monocular variant (no calibration): homography from image i to image j over SIFT matches.

    Returns:
        (H (3, 3) or None, shift_px (2,) of the image centre from i to j, number of inliers). For a down-looking
        camera over a near-planar seafloor, the camera moves opposite to the shift (direction only: no scale).
    """
    import cv2

    ia, ib, _ = match_descriptors(desc_i, desc_j, ratio, True)
    if len(ia) < 8:
        return None, np.full(2, np.nan), 0
    H, inl = cv2.findHomography(uv_i[ia], uv_j[ib], cv2.RANSAC, threshold_px)
    if H is None:
        return None, np.full(2, np.nan), 0
    c = np.array([(image_size[0] - 1) / 2, (image_size[1] - 1) / 2, 1.0])
    c2 = H @ c
    return H, c2[:2] / c2[2] - c[:2], int(inl.sum())
