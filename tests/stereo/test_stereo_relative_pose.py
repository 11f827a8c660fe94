"""Relative pose between stereo pairs: accuracy, covariance consistency, rejection reasons; the monocular variant on
the real Sparus clip against its navigation."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from stereo.config import RelativePoseConfig
from stereo.pair import StereoPoints
from stereo.relative_pose import pose_error, pose_log, relative_pose, so3_exp


def _stereo_cov(P: np.ndarray, f: float = 600.0, B: float = 0.1, s: float = 0.5) -> np.ndarray:
    """Covariances shaped like stereo triangulation: depth sigma Z^2 s sqrt2 / (f B), lateral Z s / f."""
    n = len(P)
    C = np.zeros((n, 3, 3))
    Z = P[:, 2]
    C[:, 0, 0] = C[:, 1, 1] = (Z * s / f) ** 2
    C[:, 2, 2] = 2 * (Z ** 2 * s / (f * B)) ** 2
    return C


def _pair_points(rng, T_i_j, n=400, n_outliers=80, noise=True):
    """Seafloor points seen from camera i and camera j, with shared descriptors; returns (sp_i, sp_j)."""
    P_i = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.9, 0.9, n), 2.0 + 0.2 * rng.normal(size=n)])
    P_j = (P_i - T_i_j[:3, 3]) @ T_i_j[:3, :3]  # R^T (p - t)
    C_i, C_j = _stereo_cov(P_i), _stereo_cov(P_j)
    if noise:
        P_i = P_i + np.einsum("nij,nj->ni", np.linalg.cholesky(C_i), rng.normal(size=(n, 3)))
        P_j = P_j + np.einsum("nij,nj->ni", np.linalg.cholesky(C_j), rng.normal(size=(n, 3)))
    desc = rng.normal(size=(n, 128)).astype(np.float32)
    d_j = desc + 0.05 * rng.normal(size=desc.shape).astype(np.float32)
    # outliers: wrong 3D points under matching descriptors
    P_j[:n_outliers] += rng.uniform(-0.5, 0.5, (n_outliers, 3))

    def sp(P, C, d):
        return StereoPoints(P, C, np.zeros((len(P), 2)), d, 0.0, 0.5)

    return sp(P_i, C_i, desc), sp(P_j, C_j, d_j)


def _T(w, t):
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.asarray(w, float))
    T[:3, 3] = t
    return T


def test_relative_pose_accurate_with_outliers():
    rng = np.random.default_rng(3)
    T = _T([0.05, -0.03, 0.4], [0.6, -0.3, 0.05])
    sp_i, sp_j = _pair_points(rng, T)
    res = relative_pose(sp_i, sp_j, RelativePoseConfig(), 0, 1)
    assert res.accepted, res.reason
    dt, dr = pose_error(res.cam_i_T_cam_j, T)
    assert dt < 0.01 and dr < 0.3, (dt, dr)
    assert res.n_inliers > 280 and not set(res.inliers_j.tolist()) & set(range(60))


def test_relative_pose_covariance_is_consistent():
    """Normalised estimation error squared averages ~6 (the DOF) when the covariance is right, in GTSAM's frame."""
    rng = np.random.default_rng(5)
    T = _T([0.02, 0.01, -0.2], [0.3, 0.2, 0.0])
    nees = []
    for _ in range(30):
        sp_i, sp_j = _pair_points(rng, T, n=150, n_outliers=0)
        res = relative_pose(sp_i, sp_j, RelativePoseConfig(), 0, 1)
        assert res.accepted, res.reason
        e = pose_log(np.linalg.inv(T) @ res.cam_i_T_cam_j)  # right perturbation: T_est = T Exp(e)
        nees.append(e @ np.linalg.solve(res.covariance, e))
    assert 3.0 < np.mean(nees) < 10.0, np.mean(nees)


def test_relative_pose_rejects_with_reasons():
    rng = np.random.default_rng(0)
    T = _T([0, 0, 0.1], [0.2, 0, 0])
    sp_i, sp_j = _pair_points(rng, T)
    # unrelated views: matches are random
    sp_k = StereoPoints(sp_j.points_cam_m, sp_j.points_cov_m2, sp_j.uv_left_px,
                        rng.normal(size=sp_j.descriptors.shape).astype(np.float32), 0.0, 0.5)
    res = relative_pose(sp_i, sp_k, RelativePoseConfig(), 0, 2)
    assert not res.accepted and "too few" in res.reason
    # a navigation prior that disagrees by 0.5 m
    prior = T.copy()
    prior[0, 3] += 0.5
    res = relative_pose(sp_i, sp_j, RelativePoseConfig(), 0, 1, prior_T=prior, prior_cov=np.eye(6) * 1e-4)
    assert not res.accepted and "disagrees with navigation" in res.reason


def test_sparus_chained_image_motion_matches_navigation(stereo_data):
    """Monocular variant on the real clip (no intrinsics, no stereo): homographies between consecutive frames,
    chained, give the direction of motion; compared with the vehicle's navigation rotated into the image.

    The snippet's camera frame is x = image up, y = image left, z up out of the image (found for this clip: the
    source does not document it); its world frame has z up. The camera moves opposite to the image shift.
    """
    import cv2
    from scipy.spatial.transform import Rotation

    from stereo.config import FeatureConfig
    from stereo.features import extract
    from stereo.relative_pose import homography_motion

    d = stereo_data("sparus_seafloor_clip")
    rows = list(csv.DictReader(open(d / "sparus_snippet.csv")))
    ts = np.array([float(r["ts"]) for r in rows])
    xyz = np.array([[float(r[k]) for k in "xyz"] for r in rows])
    q = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])
    t0 = float(open(d / "sparus_time_offset.yaml").read().split(":")[1])
    frames = sorted((d / "frames_sparus").glob("frame_*.png"))
    stamps = t0 + np.arange(len(frames)) / 5.0
    cfg = FeatureConfig(contrast_threshold=0.01, clahe_clip=3.0)
    feats = [extract(cv2.imread(str(p), 0), cfg) for p in frames]
    shifts, n_inl = [], []
    for a, b in zip(feats, feats[1:]):
        H, s, k = homography_motion(a.uv_px, a.descriptors, b.uv_px, b.descriptors, (384, 288))
        assert H is not None
        shifts.append(s)
        n_inl.append(k)
    assert min(n_inl) > 150
    shifts = np.array(shifts)
    # camera motion in the snippet's camera axes (x = image up = -v, y = image left = -u), moving against the shift
    motion_cam = np.column_stack([shifts[:, 1], shifts[:, 0], np.zeros(len(shifts))])
    mid = 0.5 * (stamps[1:] + stamps[:-1])
    R_mid = Rotation.from_quat(q[np.searchsorted(ts, mid).clip(0, len(ts) - 1)]).as_matrix()
    motion_world = np.einsum("nij,nj->ni", R_mid, motion_cam)[:, :2]
    pos = np.column_stack([np.interp(stamps, ts, xyz[:, k]) for k in range(2)])

    def angle(v):
        return np.degrees(np.arctan2(v[1], v[0]))

    # whole clip: chained image motion vs the navigation's displacement
    err_total = (angle(motion_world.sum(0)) - angle(pos[-1] - pos[0]) + 180) % 360 - 180
    assert abs(err_total) < 15, err_total
    # The navigation jumps by 0.1-0.5 m between its updates (filter corrections) while the clip moves ~0.7 m, so
    # only the whole clip's direction is a meaningful check (about +-15 deg of navigation noise). A wrong axis
    # convention (image right instead of left) is 27 deg off, a reversed one 180 deg.
    print("SPARUS chained image motion vs navigation, angle error deg:", round(err_total, 1))
    assert abs(err_total) < 15, err_total


def test_sampled_prefilter_rejects_unrelated_pairs_and_keeps_the_estimate_of_related_ones():
    rng = np.random.default_rng(2)
    T = _T([0.02, 0, 0.2], [0.3, 0.1, 0])
    sp_i, sp_j = _pair_points(rng, T, n=1200, n_outliers=100)
    unrelated = StereoPoints(sp_j.points_cam_m, sp_j.points_cov_m2, sp_j.uv_left_px,
                             rng.normal(size=sp_j.descriptors.shape).astype(np.float32), 0.0, 0.5)
    res = relative_pose(sp_i, unrelated, RelativePoseConfig(), 0, 2)
    assert not res.accepted and "in a 1/4 sample" in res.reason
    full = relative_pose(sp_i, unrelated, RelativePoseConfig(prefilter_step=1), 0, 2)
    assert not full.accepted and "too few" in full.reason  # what the full matching concludes too
    a = relative_pose(sp_i, sp_j, RelativePoseConfig(guide_sigma=0.0), 0, 1)
    b = relative_pose(sp_i, sp_j, RelativePoseConfig(prefilter_step=1), 0, 1)
    assert a.accepted and b.accepted and a.n_inliers == b.n_inliers
    assert np.array_equal(a.cam_i_T_cam_j, b.cam_i_T_cam_j)
    # guided by the sample's pose (the default), the full matching finds the same estimate to within its noise
    c = relative_pose(sp_i, sp_j, RelativePoseConfig(), 0, 1)
    dt, dr = pose_error(c.cam_i_T_cam_j, b.cam_i_T_cam_j)
    assert c.accepted and abs(c.n_inliers - b.n_inliers) < 0.03 * b.n_inliers and dt < 1e-3 and dr < 0.05


def test_candidate_matching_equals_masked_matching():
    from stereo.matching import match_candidates, match_descriptors

    rng = np.random.default_rng(4)
    a = rng.normal(size=(300, 128)).astype(np.float32)
    b = np.vstack([a[:200] + 0.3 * rng.normal(size=(200, 128)), rng.normal(size=(150, 128))]).astype(np.float32)
    mask = rng.random((300, 350)) < 0.05
    mask[np.arange(200), np.arange(200)] = True
    ia, ib, _ = match_descriptors(a, b, 0.8, True, mask.copy())
    ca, cb = np.nonzero(mask)
    perm = rng.permutation(len(ca))  # in any order
    ja, jb = match_candidates(a, b, ca[perm], cb[perm], 0.8, True)
    assert len(ia) > 150
    assert set(zip(ia.tolist(), ib.tolist())) == set(zip(ja.tolist(), jb.tolist()))


@pytest.mark.parametrize("T", [_T([0.01, -0.01, 0.05], [0.25, 0.02, 0.01]),  # consecutive pairs
                               _T([0.03, 0.02, 1.2], [0.6, -0.9, 0.1])])  # a loop closure, turned
def test_matching_guided_by_the_sample_pose_finds_what_full_matching_finds(T):
    """The default: the 1/4 sample's pose guides the full matching. Same inliers (>= 98 %) and the same accuracy
    as matching all against all."""
    rng = np.random.default_rng(8)
    sp_i, sp_j = _pair_points(rng, T, n=1500, n_outliers=100)
    full = relative_pose(sp_i, sp_j, RelativePoseConfig(guide_sigma=0.0), 0, 1)
    guided = relative_pose(sp_i, sp_j, RelativePoseConfig(), 0, 1)
    assert full.accepted and guided.accepted, (full.reason, guided.reason)
    same = set(zip(full.inliers_i.tolist(), full.inliers_j.tolist())) & \
        set(zip(guided.inliers_i.tolist(), guided.inliers_j.tolist()))
    assert len(same) >= 0.98 * full.n_inliers, (len(same), full.n_inliers)
    for res in (full, guided):
        dt, dr = pose_error(res.cam_i_T_cam_j, T)
        assert dt < 0.005 and dr < 0.2, (dt, dr)
    # really guided: a wrong guide finds next to nothing
    from stereo.relative_pose import guided_matches

    ia, _ = guided_matches(sp_i, sp_j, T @ _T([0, 0, 0], [0.2, 0, 0]), 4.0)
    assert len(ia) < 0.2 * full.n_matches
