"""Per-pair stereo: matching in the epipolar band, triangulation and its covariance, against truth."""

from __future__ import annotations

import numpy as np
import pytest

from core.camera import StereoCalibration
from stereo.config import MatchingConfig, StereoConfig
from stereo.matching import match_descriptors
from stereo.pair import process_pair
from stereo.rectify import rectify
from stereo.triangulation import triangulate_rectified


def _middlebury(stereo_data):
    from stereo.preprocess import load_raw_image

    d = stereo_data("middlebury_motorcycle")
    left = load_raw_image(d / "motorcycle_left.png", None)
    right = load_raw_image(d / "motorcycle_right.png", None)
    f, cx, cy, doffs, B = 994.978, 311.193, 254.877, 31.086, 0.193001
    K1 = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    K2 = K1.copy()
    K2[0, 2] = cx + doffs
    calib = StereoCalibration((left.shape[1], left.shape[0]), K1, np.zeros(5), K2, np.zeros(5), np.eye(3),
                              [-B, 0, 0])
    disp = np.load(d / "motorcycle_disp.npz")["arr_0"]
    return left, right, calib, disp, (f, doffs, B)


@pytest.mark.parametrize("method", ["lk", "sift"])
def test_middlebury_depth_within_1_percent(stereo_data, method):
    left, right, calib, disp, (f, doffs, B) = _middlebury(stereo_data)
    sp = process_pair(left, right, calib, StereoConfig(matching=MatchingConfig(method=method)))
    assert len(sp) > 800
    u, v = np.round(sp.uv_left_px.T).astype(int)
    d_gt = disp[v, u]
    ok = np.isfinite(d_gt)
    z_gt = B * f / (d_gt[ok] + doffs)
    rel = np.abs(sp.points_cam_m[ok, 2] - z_gt) / z_gt
    assert ok.sum() > 800
    assert np.median(rel) < 0.01, np.median(rel)
    # the contract's arrays
    assert sp.points_cov_m2.shape == (len(sp), 3, 3) and sp.descriptors.shape == (len(sp), 128)
    assert sp.descriptors.dtype == np.float32


def test_ratio_and_mutual_checks():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 128)).astype(np.float32)
    b = np.vstack([a[:30] + 0.05 * rng.normal(size=(30, 128)), rng.normal(size=(40, 128))]).astype(np.float32)
    ia, ib, _ = match_descriptors(a, b, 0.8, True)
    assert set(zip(ia.tolist(), ib.tolist())) == {(i, i) for i in range(30)}
    # a duplicated target fails the ratio test
    b2 = np.vstack([b, b[:5]])
    ia2, _, _ = match_descriptors(a, b2, 0.8, True)
    assert not set(range(5)) & set(ia2.tolist())


def _synthetic_rig():
    K = np.array([[800.0, 0, 330], [0, 800, 250], [0, 0, 1]])
    rvec = np.array([0.01, -0.02, 0.005])
    import cv2

    R = cv2.Rodrigues(rvec)[0]
    dist = np.array([-0.1, 0.05, 0.001, -0.001, 0.0])
    return StereoCalibration((680, 512), K, dist, K * [[1.01], [1.01], [1]], dist * 0.5, R, [-0.12, 0.002, 0.001])


def test_triangulation_recovers_points_through_distortion_and_rectification():
    import cv2

    calib = _synthetic_rig()
    rect = rectify(calib)
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.8, 0.8, 200), rng.uniform(-0.6, 0.6, 200), rng.uniform(1.5, 3.0, 200)])
    uvl = cv2.projectPoints(P, np.zeros(3), np.zeros(3), calib.K_left, calib.dist_left)[0].reshape(-1, 2)
    uvr = cv2.projectPoints(P, cv2.Rodrigues(calib.right_R_left)[0], calib.right_t_left_m, calib.K_right,
                            calib.dist_right)[0].reshape(-1, 2)
    rl, rr = rect.rectify_points(uvl, "left"), rect.rectify_points(uvr, "right")
    assert np.abs(rl[:, 1] - rr[:, 1]).max() < 0.05  # rows are epipolar lines
    pts, cov = triangulate_rectified(rl, rr, rect, 0.5)
    assert np.abs(pts - P).max() < 1e-3
    assert np.allclose(rect.unrectify_points_left(rl), uvl, atol=1e-3)
    # covariance matches Monte Carlo of the pixel noise
    i = 7
    noise = rng.normal(scale=0.5, size=(4000, 3))
    ul = rl[i, 0] + noise[:, 0]
    ur = rr[i, 0] + noise[:, 2]
    v = rl[i, 1] + noise[:, 1] * np.sqrt(0.5)
    mc, _ = triangulate_rectified(np.column_stack([ul, v]), np.column_stack([ur, v]), rect, 0.5)
    emp = np.cov(mc.T)
    assert np.allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(cov[i])), rtol=0.1)


def test_banded_matching_equals_masked_matching():
    from stereo.matching import epipolar_mask, match_banded

    rng = np.random.default_rng(2)
    n = 600
    uvl = np.column_stack([rng.uniform(0, 680, n), rng.uniform(0, 512, n)])
    disp = rng.uniform(5, 60, n)
    uvr = np.column_stack([uvl[:, 0] - disp, uvl[:, 1] + rng.normal(0, 0.5, n)])
    dl = rng.normal(size=(n, 128)).astype(np.float32)
    dr = (dl + 0.3 * rng.normal(size=(n, 128))).astype(np.float32)
    perm = rng.permutation(n)
    uvr, dr = uvr[perm], dr[perm]
    cfg = MatchingConfig()
    a, b, _ = match_descriptors(dl, dr, cfg.ratio, True, epipolar_mask(uvl, uvr, cfg))
    c, d = match_banded(uvl, dl, uvr, dr, cfg)
    assert len(a) > 0.8 * n
    assert set(zip(a.tolist(), b.tolist())) == set(zip(c.tolist(), d.tolist()))


def test_descriptors_of_some_keypoints_are_those_they_have_among_all(stereo_data):
    """process_pair describes only the keypoints that became points: each descriptor must be the one that the
    keypoint gets when all are described (OpenCV's scale space and sampling do not depend on the others)."""
    from stereo.config import FeatureConfig
    from stereo.features import describe, detect, detect_keypoints, to_detector_image

    left, *_ = _middlebury(stereo_data)
    cfg = FeatureConfig()
    img = to_detector_image(left, 1.0, cfg)
    kps = detect_keypoints(img, cfg)
    every = detect(img, cfg, 1.0)
    assert len(kps) == len(every) > 1000
    some = np.sort(np.random.default_rng(0).choice(len(kps), len(kps) // 3, replace=False))
    part = describe(img, [kps[k] for k in some], cfg, 1.0)
    assert np.array_equal(part.descriptors, every.descriptors[some])
    assert np.array_equal(part.uv_px, every.uv_px[some])


def test_keypoints_spread_over_the_image_not_only_where_texture_is_strong():
    """A dim half (the edge of the light cone) keeps its share of the keypoints, so the pair mesh has no holes there;
    OpenCV's own n-strongest selection leaves it nearly empty (the reason for FeatureConfig.bucket_px)."""
    import cv2

    from stereo.config import FeatureConfig
    from stereo.features import extract

    rng = np.random.default_rng(3)
    noise = cv2.GaussianBlur(rng.random((512, 680)).astype(np.float32), (0, 0), 2.0)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    img = np.where(np.arange(680)[None, :] < 340, 0.5 + 0.2 * (noise - 0.5), 0.5 + 0.45 * (noise - 0.5))
    img = np.clip(img, 0, 1).astype(np.float32)
    cfg = FeatureConfig(n_features=1000, clahe_clip=0.0)

    def dim_share(f):
        return float(np.mean(f.uv_px[:, 0] < 340))

    spread = extract(img, cfg, 1.0)
    strongest = extract(img, FeatureConfig(n_features=1000, clahe_clip=0.0, bucket_px=0.0), 1.0)
    assert len(spread) == 1000 and len(strongest) == 1000
    assert dim_share(strongest) < 0.15
    assert 0.35 < dim_share(spread) < 0.65
    assert spread.descriptors.shape == (1000, 128)


def _render_plane_pair(calib, depth_m: float = 2.0, tilt: float = 0.15):
    """Left and right images of a textured plane Z = depth + tilt * X (left camera frame), through each camera's
    distortion, and the plane's true depth at any left pixel."""
    import cv2

    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.random((1400, 1400)).astype(np.float32), (0, 0), 1.5)
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    texel_m = 0.002  # texture covers 2.8 m x 2.8 m centred on the optical axis

    def render(K, dist, R, t):  # camera pose: x_cam = R x_left + t
        w, h = calib.image_size
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        ray = cv2.undistortPoints(np.stack([uu.ravel(), vv.ravel()], 1)[:, None], K, dist).reshape(-1, 2)
        d_cam = np.column_stack([ray, np.ones(len(ray))])
        d_left = d_cam @ R  # R^T d
        c_left = -R.T @ t
        # plane n.x = depth with n = (-tilt, 0, 1)
        n = np.array([-tilt, 0.0, 1.0])
        lam = (depth_m - n @ c_left) / (d_left @ n)
        X = c_left + lam[:, None] * d_left
        mx = (X[:, 0] / texel_m + 700).reshape(h, w).astype(np.float32)
        my = (X[:, 1] / texel_m + 700).reshape(h, w).astype(np.float32)
        return cv2.remap(tex, mx, my, cv2.INTER_CUBIC)

    left = render(calib.K_left, calib.dist_left, np.eye(3), np.zeros(3))
    right = render(calib.K_right, calib.dist_right, calib.right_R_left, np.ravel(calib.right_t_left_m))
    return left, right, lambda P: depth_m + tilt * P[:, 0]


@pytest.mark.parametrize("method", ["lk", "sift"])
def test_stereo_methods_recover_a_tilted_plane(method):
    """Both ways of finding the right image's correspondences triangulate a rendered plane to its true depth;
    Lucas-Kanade keeps at least as many points as SIFT matching, at half the features' cost."""
    calib = _synthetic_rig()
    left, right, plane_z = _render_plane_pair(calib)
    sp = process_pair(left, right, calib, StereoConfig(matching=MatchingConfig(method=method)))
    P = sp.points_cam_m
    rel = np.abs(P[:, 2] - plane_z(P)) / plane_z(P)
    assert len(sp) > 1500, len(sp)
    # measured: lk 0.033 % / 0.10 %, sift 0.040 % / 0.17 %
    assert np.median(rel) < 0.001, np.median(rel)
    assert np.percentile(rel, 95) < 0.004, np.percentile(rel, 95)
    if method == "lk":
        sift = process_pair(left, right, calib, StereoConfig(matching=MatchingConfig(method="sift")))
        assert len(sp) >= len(sift)
        # n_right: the tracks kept
        assert sp.n_left == StereoConfig().features.n_features and len(sp) <= sp.n_right <= sp.n_left


def test_unknown_stereo_method_is_a_clear_error():
    calib = _synthetic_rig()
    img = np.zeros((512, 680), np.float32)
    with pytest.raises(ValueError, match="stereo.matching.method"):
        process_pair(img, img, calib, StereoConfig(matching=MatchingConfig(method="census")))
