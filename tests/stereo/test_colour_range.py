"""The range-aware colour model against images made by the simulator's own image formation (two strobes fore and aft,
their beam and incidence, 1/d^2, water both ways, vignetting, backscatter) over a tilted seabed of known albedo at
ranges of 1.5-3.5 m: corrected images must be proportional to the albedo, far better than the altitude model's."""

from __future__ import annotations

import numpy as np
import pytest

from stereo.preprocess import ColourModel, range_grid, ray_scale_grid

W, H = 160, 120
K = np.array([[200.0, 0, W / 2], [0, 200.0, H / 2], [0, 0, 1]])
ATTEN = np.array([0.45, 0.12, 0.10])
BACKSCATTER = np.array([0.015, 0.05, 0.06])


def _render(albedo: np.ndarray, altitude: float, tilt: float, strobe_m: float = 0.75):
    """Linear image (H, W, 3) of a plane z = altitude + tilt * x seen by a camera at the origin looking down +z,
    lit by two strobes at x = +-strobe_m (as simulation.render), and its points (H*W, 3)."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    # ray t * d meets z = altitude + tilt * x: t = altitude / (d_z - tilt d_x)
    t = altitude / (rays[..., 2] - tilt * rays[..., 0])
    p = rays * t[..., None]
    r = np.linalg.norm(p, axis=-1)
    n = np.array([-tilt, 0.0, 1.0]) / np.hypot(tilt, 1.0)
    irr = np.zeros((H, W, 3))
    for sgn in (1.0, -1.0):
        L = np.array([sgn * strobe_m, 0, 0]) - p
        d2 = (L * L).sum(-1)
        g = np.clip(-(L @ n), 0, None) * np.clip(L[..., 2] * -1.0, 0, None) / (d2 * d2)
        irr += g[..., None] * np.exp(-np.sqrt(d2)[..., None] * ATTEN)
    water = np.exp(-r[..., None] * ATTEN)
    rho2 = ((u - K[0, 2]) ** 2 + (v - K[1, 2]) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    vig = (1 - 0.35 * rho2 * (0.6 + 0.4 * rho2))[..., None]
    img = albedo * irr * water * vig * 3.8 + BACKSCATTER * (1 - water) * vig
    return np.clip(img, 0, 1).astype(np.float32), p.reshape(-1, 3), np.stack([u, v], -1).reshape(-1, 2)


def _albedo(rng) -> np.ndarray:
    import cv2

    base = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 3)
    base = (base - base.mean()) / (base.std() + 1e-6)
    a = np.clip(0.5 + 0.15 * base, 0.1, 0.95)[..., None] * np.array([0.9, 1.0, 0.8])
    return a.astype(np.float32)


def _dive(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    shots = []
    for k in range(n):
        alt = rng.uniform(1.5, 3.5)
        tilt = rng.uniform(-0.3, 0.3)
        albedo = _albedo(rng)
        img, pts, uv = _render(albedo, alt, tilt)
        # the stereo points: a sparse, noisy sample of the surface
        pick = rng.choice(len(pts), 600, replace=False)
        noisy = pts[pick] * (1 + rng.normal(0, 0.003, (600, 1)))
        shots.append((img, albedo, alt, noisy, uv[pick]))
    return shots


def _fit(shots, kind: str):
    grids = [ColourModel.statistics_grid(s[0], 32) for s in shots]
    alts = [s[2] for s in shots]
    if kind == "altitude":
        return ColourModel.fit_grids(grids, (H, W), alts), None
    gshape = grids[0].shape[:2]
    ranges = [range_grid(s[3], s[4], (W, H), gshape) for s in shots]
    return ColourModel.fit_range(grids, ranges, (H, W), ray_scale_grid(K, (W, H), gshape), alts), gshape


def _relative_error(out: np.ndarray, albedo: np.ndarray) -> float:
    """RMS of the corrected image over the albedo after one gain per channel, relative to the mean albedo."""
    errs = []
    for c in range(3):
        o, a = out[..., c].ravel(), albedo[..., c].ravel()
        g = (o @ a) / (a @ a)
        errs.append(np.sqrt(np.mean((o / g - a) ** 2)) / a.mean())
    return float(np.mean(errs))


@pytest.fixture(scope="module")
def shots():
    return _dive(60)


def test_range_model_makes_images_proportional_to_the_albedo(shots):
    rng_model, gshape = _fit(shots, "range")
    alt_model, _ = _fit(shots, "altitude")
    test = _dive(8, seed=1)
    err_range, err_alt, err_flat = [], [], []
    for img, albedo, alt, pts, uv in test:
        rg = range_grid(pts, uv, (W, H), gshape)
        err_range.append(_relative_error(rng_model.apply(img, alt, rg), albedo))
        err_flat.append(_relative_error(rng_model.apply(img, alt), albedo))  # the altitude fallback
        err_alt.append(_relative_error(alt_model.apply(img, alt), albedo))
    # the lighting varies by a factor of several over an image and between images; what is left is small
    assert np.mean(err_range) < 0.09, err_range
    assert np.mean(err_range) < 0.6 * np.mean(err_alt), (np.mean(err_range), np.mean(err_alt))
    # without the points, the flat seabed at the DVL altitude is worse on tilted ground, but still beats nothing
    assert np.mean(err_range) < np.mean(err_flat)
    # across images: one albedo looks the same at 1.5 m as at 3.5 m (the gain per image is what seams show)
    levels = [rng_model.apply(s[0], s[2], range_grid(s[3], s[4], (W, H), gshape))[..., 1].mean() / s[1][..., 1].mean()
              for s in test]
    assert np.std(levels) / np.mean(levels) < 0.03, levels


def test_range_model_saves_loads_and_works_at_other_sizes(shots, tmp_path):
    model, gshape = _fit(shots[:20], "range")
    assert model.kind == "range" and 1.5 < model.range_ref_m < 4.0
    p = tmp_path / "colour_model.npz"
    model.save(p)
    again = ColourModel.load(p)
    img, _, alt, pts, uv = shots[0]
    rg = range_grid(pts, uv, (W, H), gshape)
    assert again.kind == "range" and np.allclose(again.apply(img, alt, rg), model.apply(img, alt, rg))
    big = np.repeat(np.repeat(img, 2, 0), 2, 1)
    assert model.apply(big, alt, rg).shape == (2 * H, 2 * W, 3)
    u16 = (img * 65535).astype(np.uint16)
    assert np.allclose(model.apply(u16, alt, rg), model.apply(img, alt, rg), atol=2e-3)
    # no range and no altitude: the image-space pattern at the reference range
    assert np.isfinite(model.apply(img)).all()


def test_range_grid_ignores_outliers_and_leaves_far_cells_unknown():
    rng = np.random.default_rng(3)
    uv = np.column_stack([rng.uniform(0, W / 2, 300), rng.uniform(0, H, 300)])  # the left half only
    pts = np.column_stack([np.zeros(300), np.zeros(300), np.full(300, 2.0)])
    pts[:5, 2] = 40.0  # mismatches
    g = range_grid(pts, uv, (W, H), (12, 16))
    assert np.allclose(g[:, :7], 2.0, atol=1e-6)
    assert np.isnan(g[:, -4:]).all()
    assert np.isnan(range_grid(np.zeros((0, 3)), np.zeros((0, 2)), (W, H), (12, 16))).all()


def test_constant_range_dive_learns_no_range_slope():
    """Flown at one altitude over flat ground, range and albedo cannot be told apart: the ridge keeps the slope
    near zero instead of fitting noise."""
    rng = np.random.default_rng(5)
    shots = []
    for _ in range(30):
        albedo = _albedo(rng)
        img, pts, uv = _render(albedo, 2.0, 0.0)
        shots.append((img, albedo, 2.0, pts[::50], uv[::50]))
    model, _ = _fit(shots, "range")
    assert np.abs(model.range_coef[..., 1]).max() < 0.5
