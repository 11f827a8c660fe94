"""Rendered images against the truth: ray geometry, the texture where projection says, SIFT and epipolar lines."""

import cv2
import numpy as np
import pytest

import simulation
from core.frames import invert_pose
from simulation.render import demosaic_rggb, make_renderer, render_pair


@pytest.fixture(scope="module")
def tiny():
    return simulation.simulate_nav("tiny", 7)


@pytest.fixture(scope="module")
def tiny_ideal(tiny):
    r = make_renderer(tiny, ideal=True)
    return r, [render_pair(tiny, i, r, return_hits=True) for i in (3, 20)]


def project(points_world: np.ndarray, world_T_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's own projection (an independent path from the renderer's inverted lens model)."""
    cam_T_world = invert_pose(world_T_cam)
    rvec, _ = cv2.Rodrigues(cam_T_world[:3, :3])
    uv, _ = cv2.projectPoints(points_world.reshape(-1, 1, 3), rvec, cam_T_world[:3, 3], K, dist)
    return uv.reshape(-1, 2)


def mesh_depth(terrain, north: np.ndarray, east: np.ndarray) -> np.ndarray:
    """Depth of the triangle mesh (each cell split along its (i, j+1)-(i+1, j) diagonal) at points."""
    fi = (north - terrain.north0_m) / terrain.cell_m
    fj = (east - terrain.east0_m) / terrain.cell_m
    i, j = np.floor(fi).astype(int), np.floor(fj).astype(int)
    di, dj = fi - i, fj - j
    z = terrain.depth_m
    za, zb, zc, zd = z[i, j], z[i, j + 1], z[i + 1, j], z[i + 1, j + 1]
    lower = di + dj <= 1
    return np.where(lower, za + di * (zc - za) + dj * (zb - za), zd + (1 - di) * (zb - zd) + (1 - dj) * (zc - zd))


def test_rays_hit_the_terrain_mesh_and_reproject_onto_their_pixels(tiny, tiny_ideal):
    _, pairs = tiny_ideal
    cal = tiny.calibration
    for idx, pair in zip((3, 20), pairs):
        T_left = tiny.truth_cam.world_T_x[idx]
        T_right = T_left @ invert_pose(cal.right_T_left)
        for hits, T, K, dist in ((pair.hits_left, T_left, cal.K_left, cal.dist_left),
                                 (pair.hits_right, T_right, cal.K_right, cal.dist_right)):
            h, w, _ = hits.shape
            pts = hits.reshape(-1, 3)
            assert np.isfinite(pts).all(), "every ray must hit the seafloor"
            # On the mesh (float32 casting about the terrain centre: micrometres).
            assert np.abs(pts[:, 2] - mesh_depth(tiny.terrain, pts[:, 0], pts[:, 1])).max() < 2e-4
            # Back through OpenCV's lens model onto the pixel centre the ray came from.
            u, v = np.meshgrid(np.arange(w), np.arange(h))
            err = np.linalg.norm(project(pts, T, K, dist) - np.column_stack([u.ravel(), v.ravel()]), axis=1)
            assert err.max() < 0.01, f"pair {idx}: ray reprojects {err.max():.4f} px off its pixel"
            # And the camera sees the seafloor at about the survey altitude.
            rng = np.linalg.norm(pts - T[:3, 3], axis=1)
            assert 1.5 < np.median(rng) < 3.0


def _shift_estimate(image: np.ndarray, uv: np.ndarray, expected: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares (du, dv) that best explains image(uv + d) = expected, and the RMS residual after it."""
    gy, gx = np.gradient(image.astype(np.float64))
    sample = lambda a, p: cv2.remap(a.astype(np.float32), p[:, 0].astype(np.float32).reshape(-1, 1),  # noqa: E731
                                    p[:, 1].astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR).ravel()
    d = np.zeros(2)
    for _ in range(3):  # Gauss-Newton
        p = uv + d
        r = sample(image, p) - expected
        J = np.column_stack([sample(gx, p), sample(gy, p)])
        d = d - np.linalg.lstsq(J, r, rcond=None)[0]
    r = sample(image, uv + d) - expected
    return d, float(np.sqrt(np.mean(r * r)))


def test_true_terrain_points_project_where_the_texture_is(tiny, tiny_ideal):
    """Project mesh vertices through the true pose and calibration; the rendered texture is there to < 0.05 px."""
    _, pairs = tiny_ideal
    cal = tiny.calibration
    terrain = tiny.terrain
    verts, _ = terrain.mesh()
    gsd = tiny.config.survey.altitude_m / cal.K_left[0, 0]
    for idx, pair in zip((3, 20), pairs):
        T_left = tiny.truth_cam.world_T_x[idx]
        uv = project(verts, T_left, cal.K_left, cal.dist_left)
        w, h = cal.image_size
        inside = (uv[:, 0] > 3) & (uv[:, 0] < w - 4) & (uv[:, 1] > 3) & (uv[:, 1] < h - 4)
        pts, uv = verts[inside], uv[inside]
        # Visible: the ray through the nearest pixel hits this vertex, not a ridge in front of it.
        near = pair.hits_left[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
        vis = np.linalg.norm(near - pts, axis=1) < 4 * gsd
        pts, uv = pts[vis], uv[vis]
        assert len(pts) > 2000
        expected = terrain.albedo(pts[:, 0], pts[:, 1], gsd, tiny.config.render.min_wavelength_px)[:, 1]
        image = pair.left_rgb[..., 1]
        d, rms = _shift_estimate(image, uv, expected)
        assert np.linalg.norm(d) < 0.05, f"pair {idx}: texture is {d} px from where the truth projects it"
        assert rms < 0.25 * np.std(expected)
        # The check can fail: with the projection moved by half a pixel it finds that half pixel.
        d_wrong, _ = _shift_estimate(image, uv + np.array([0.5, -0.3]), expected)
        np.testing.assert_allclose(d_wrong, [-0.5, 0.3], atol=0.06)
        # The right camera too (its grey response to the same albedo).
        T_right = T_left @ invert_pose(cal.right_T_left)
        uvr = project(pts, T_right, cal.K_right, cal.dist_right)
        ok = (uvr[:, 0] > 3) & (uvr[:, 0] < w - 4) & (uvr[:, 1] > 3) & (uvr[:, 1] < h - 4)
        grey = terrain.albedo(pts[ok, 0], pts[ok, 1], gsd, tiny.config.render.min_wavelength_px) @ np.array(
            [0.25, 0.5, 0.25])
        dr, _ = _shift_estimate(pair.right_grey, uvr[ok], grey)
        assert np.linalg.norm(dr) < 0.05


def _grey8(img16: np.ndarray, bayer: bool) -> np.ndarray:
    g = cv2.cvtColor(demosaic_rggb(img16), cv2.COLOR_BGR2GRAY) if bayer else img16
    return cv2.normalize(g.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def epipolar_errors(calib, left8: np.ndarray, right8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (px, undistorted right image) of SIFT matches from their epipolar lines, and their disparities."""
    sift = cv2.SIFT_create()
    kl, dl = sift.detectAndCompute(left8, None)
    kr, dr = sift.detectAndCompute(right8, None)
    matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    good = [m for m, n in matches if m.distance < 0.75 * n.distance]
    pl = np.array([kl[m.queryIdx].pt for m in good])
    pr = np.array([kr[m.trainIdx].pt for m in good])
    ul = cv2.undistortPoints(pl.reshape(-1, 1, 2), calib.K_left, calib.dist_left).reshape(-1, 2)
    ur = cv2.undistortPoints(pr.reshape(-1, 1, 2), calib.K_right, calib.dist_right).reshape(-1, 2)
    t = calib.right_t_left_m
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ calib.right_R_left
    xl = np.column_stack([ul, np.ones(len(ul))])
    xr = np.column_stack([ur, np.ones(len(ur))])
    lines = xl @ E.T  # epipolar lines in the right camera's normalised plane
    dist_norm = np.abs(np.sum(lines * xr, axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    return dist_norm * calib.K_right[0, 0], pl[:, 0] - pr[:, 0]


def test_sift_matches_obey_the_epipolar_geometry(tiny_dive):
    """On the written tiny dive (noisy 12-bit Bayer images): SIFT left-right matches lie on their epipolar lines."""
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_calibration, load_images

    spec = load_dive_spec(tiny_dive / "dive.yaml")
    calib = load_calibration(tiny_dive, spec)
    pairs = load_images(tiny_dive, spec)
    folder = tiny_dive / spec.images.folder
    errs, disp = [], []
    for i in np.linspace(0, len(pairs) - 1, 6).round().astype(int):
        left = cv2.imread(str(folder / pairs.left[i]), cv2.IMREAD_UNCHANGED)
        right = cv2.imread(str(folder / pairs.right[i]), cv2.IMREAD_UNCHANGED)
        e, d = epipolar_errors(calib, _grey8(left, True), _grey8(right, False))
        errs.append(e)
        disp.append(d)
    e, d = np.concatenate(errs), np.concatenate(disp)
    inl = e < 3.0  # the ratio test lets a few wrong matches through; they are far from the line
    assert len(e) > 600 and inl.mean() > 0.9
    assert np.median(e[inl]) < 0.2 and np.percentile(e[inl], 90) < 0.5, (
        f"epipolar distance median {np.median(e[inl]):.3f} px, 90% {np.percentile(e[inl], 90):.3f} px")
    # Disparity of a 7 cm baseline at ~2 m with f = 430 px: ~15 px, right image shifted left.
    assert 10 < np.median(d[inl]) < 22


def test_sift_finds_plenty_of_features_on_every_tiny_image(tiny_dive):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_images

    spec = load_dive_spec(tiny_dive / "dive.yaml")
    pairs = load_images(tiny_dive, spec)
    sift = cv2.SIFT_create()
    counts = []
    for left, right in zip(pairs.left, pairs.right):
        for name, bayer in ((left, True), (right, False)):
            img = cv2.imread(str(tiny_dive / spec.images.folder / name), cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint16 and img.shape == (256, 340)
            assert (img & 15).max() == 0, "12-bit values are stored << 4"
            counts.append(len(sift.detect(_grey8(img, bayer), None)))
    assert min(counts) > 300, f"fewest SIFT keypoints on a 340x256 image: {min(counts)}"


def test_sift_features_at_680x512():
    sim = simulation.simulate_nav("demo", 1)
    r = make_renderer(sim)
    sift = cv2.SIFT_create()
    counts = []
    for i in np.linspace(0, len(sim.images) - 1, 5).round().astype(int):
        pair = render_pair(sim, int(i), r)
        counts += [len(sift.detect(_grey8(pair.left_bayer16, True), None)),
                   len(sift.detect(_grey8(pair.right16, False), None))]
    assert min(counts) > 1000, f"SIFT keypoints at 680x512: {counts}"


def test_underwater_image_formation():
    """Red fades first with range, strobes light the centre more than the corners, noise is there but small."""
    sim = simulation.simulate_nav("tiny", 8)
    real = render_pair(sim, 10)
    ideal = render_pair(sim, 10, ideal=True)
    ratio = real.left_rgb.reshape(-1, 3).mean(0) / ideal.left_rgb.reshape(-1, 3).mean(0)
    assert ratio[0] < 0.5 * ratio[1] and ratio[0] < 0.5 * ratio[2]
    g = real.left_rgb[..., 1] / np.maximum(ideal.left_rgb[..., 1], 1e-3)
    h, w = g.shape
    centre = np.median(g[h // 3: 2 * h // 3, w // 3: 2 * w // 3])
    corners = np.median(np.concatenate([g[: h // 8, : w // 8].ravel(), g[-h // 8:, -w // 8:].ravel()]))
    assert corners < 0.8 * centre
    dn = (real.right16 >> 4).astype(float)
    clean = np.round(real.right_grey * 4095)
    noise = dn - clean
    assert 1.0 < noise.std() < 30.0 and abs(noise.mean()) < 1.0
    assert ideal.right16.max() <= 4095 << 4
