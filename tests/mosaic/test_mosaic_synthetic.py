"""Camera-only mosaics of frames cut from one synthetic texture by known similarities: a lawnmower of strips, the
frames' placements, exposure gains, bad frames, and the blended image against the texture."""

from __future__ import annotations

import numpy as np
import pytest

from mosaic.build import Plan, build, output_frame, render
from mosaic.config import MosaicConfig
from mosaic.graph import centre_of

W, H = 240, 180


def _texture(shape=(900, 1300), seed=0) -> np.ndarray:
    """Multi-scale noise (octaves of blurred white noise) with dark and bright blobs: SIFT finds plenty in it."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros(shape, np.float32)
    for sigma, amp in ((24, 0.5), (8, 0.3), (3, 0.2), (1.2, 0.12)):
        n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
        img += amp * n / n.std()
    img = (img - img.min()) / (img.max() - img.min())
    rgb = np.dstack([img, 0.8 * img + 0.1, 0.6 * img + 0.2]).astype(np.float32)
    return np.clip(rgb, 0, 1)


def _lawnmower(strips=3, per_strip=9, step=(34.0, 120.0), origin=(180.0, 150.0), seed=1):
    """Frame centres (x, y) in texture pixels, heading (rad) and scale of a lawnmower: strips along x, alternate
    strips flown back (turned 180 degrees), a little wobble in heading and scale."""
    rng = np.random.default_rng(seed)
    out = []
    for s in range(strips):
        for k in range(per_strip):
            along = k if s % 2 == 0 else per_strip - 1 - k
            x = origin[0] + along * step[0]
            y = origin[1] + s * step[1]
            heading = (0.0 if s % 2 == 0 else np.pi) + rng.normal(0, 0.03)
            out.append((x + rng.normal(0, 2), y + rng.normal(0, 2), heading, 1.0 + rng.normal(0, 0.02)))
    return np.array(out)


def _frames(tex, poses, gains=None):
    """Frame k = the texture seen through texture_T_frame_k (centred frame pixels -> texture pixels)."""
    import cv2

    c = centre_of((W, H))
    frames, T_true = [], []
    for k, (x, y, th, s) in enumerate(poses):
        A = s * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        T = np.eye(3)
        T[:2, :2], T[:2, 2] = A, (x, y)
        T_true.append(T)
        # frame pixel -> texture pixel, for warpAffine's inverse map
        M = T @ np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]])
        img = cv2.warpAffine(tex, M[:2], (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        if gains is not None:
            img = np.clip(img * gains[k], 0, 1)
        frames.append(img.astype(np.float32))
    return frames, T_true


def _placement_error(result, T_true) -> np.ndarray:
    """Per-point error (px) of the frames' grid points in the mosaic after the best similarity onto the truth."""
    from mosaic.align import apply
    from tests.mosaic.truth_eval import umeyama

    g = np.stack(np.meshgrid(np.linspace(-W / 2, W / 2, 5), np.linspace(-H / 2, H / 2, 4)), -1).reshape(-1, 2)
    M = np.concatenate([apply(result.transforms[k], g) for k in sorted(result.transforms)])
    G = np.concatenate([apply(T_true[k], g) for k in sorted(result.transforms)])
    s, R, t = umeyama(M, G, allow_reflection=False)
    return np.linalg.norm(G - (s * M @ R.T + t), axis=1) / s


@pytest.fixture(scope="module")
def scene():
    tex = _texture()
    poses = _lawnmower()
    frames, T_true = _frames(tex, poses)
    return tex, poses, frames, T_true


CFG = MosaicConfig(feature_width_px=W, n_features=600, flat_field=False)


@pytest.fixture(scope="module")
def built(scene):
    frames = scene[2]
    return build(len(frames), lambda k: frames[k], CFG, workers=1)


def test_lawnmower_frames_are_placed_where_they_were_cut(scene, built):
    _, poses, frames, T_true = scene
    res = built
    assert len(res.transforms) == len(frames) and not res.skipped
    err = _placement_error(res, T_true)
    assert np.median(err) < 0.5 and np.percentile(err, 95) < 1.5, (np.median(err), np.percentile(err, 95))
    # the strips are joined by links between frames that are not neighbours in time
    assert res.info["links_by_kind"]["overlap"] >= 10
    assert res.info["residual_px_median"] < 0.5


def test_cross_strip_links_close_the_loops(scene, built):
    """Without links between strips, the strips hang on the turns alone: the placement is no better, and the links
    between strips are none."""
    _, _, frames, T_true = scene
    res = build(len(frames), lambda k: frames[k], MosaicConfig(**{**CFG.__dict__, "cross_strip": False}), workers=1)
    assert res.info["links_by_kind"]["overlap"] == 0
    with_links = built
    assert np.median(_placement_error(with_links, T_true)) <= np.median(_placement_error(res, T_true)) + 0.05


def test_plan_layout_proposes_the_side_by_side_frames(scene):
    from mosaic.graph import plan_layout, plan_pairs

    grid = plan_layout(27, 9, 3)
    assert grid[9].tolist() == [8, 1] and grid[17].tolist() == [0, 1]  # the second strip flown back
    pairs = set(plan_pairs(27, 9, 3, CFG))
    assert (0, 17) in pairs and (8, 9) not in pairs  # side by side; 8 and 9 are temporal neighbours
    _, _, frames, T_true = scene
    res = build(len(frames), lambda k: frames[k], MosaicConfig(**{**CFG.__dict__, "rounds": 1}),
                plan=Plan(9, 3), workers=1)
    assert np.median(_placement_error(res, T_true)) < 0.5


def test_exposure_gains_even_out_frames(scene):
    tex, poses, _, T_true = scene
    gains = np.where(np.arange(len(poses)) % 3 == 0, 1.35, 1.0) * np.linspace(0.9, 1.1, len(poses))
    frames, _ = _frames(tex * 0.7, poses, gains)
    res = build(len(frames), lambda k: frames[k], CFG, workers=1)
    g = res.gains[:, 0]
    # the solved gains undo the applied ones up to one common factor
    ratio = g * gains
    assert np.std(ratio / ratio.mean()) < 0.03, ratio


def test_bad_frames_are_skipped_with_their_reason(scene):
    from core.errors import SensorDataError

    _, _, frames, _ = scene
    frames = list(frames)
    frames[4] = np.full_like(frames[4], 0.5)  # blank

    def load(k):
        if k == 11:
            raise SensorDataError("frame_011.png: cannot read the image (truncated)")
        return frames[k]

    res = build(len(frames), load, CFG, workers=1)
    assert "featureless" in res.skipped[4] and "unreadable" in res.skipped[11]
    assert len(res.transforms) == len(frames) - 2


def test_blended_mosaic_matches_the_texture(scene, built):
    import cv2

    tex, _, frames, T_true = scene
    res = built
    M, shape, _ = output_frame(res)
    img, cov, info = render(res, lambda k: frames[k], M, shape, CFG)
    assert info["frames"] >= len(frames) - 1 and cov.mean() > 0.5
    # the texture in the mosaic's pixels, through the similarity from mosaic to texture
    from mosaic.align import apply
    from tests.mosaic.truth_eval import umeyama

    g = np.array([[0, 0], [100, 0], [0, 80.0], [-90, -60]])
    src = np.concatenate([apply(M @ res.transforms[k], g) for k in res.transforms])
    dst = np.concatenate([apply(T_true[k], g) for k in res.transforms])
    s, R, t = umeyama(src, dst, allow_reflection=False)
    A = np.hstack([s * R, t[:, None]])
    ref = cv2.warpAffine(tex, A, (shape[1], shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    a, b = img[..., 1][cov], ref[..., 1][cov]
    ncc = np.corrcoef(a, b)[0, 1]
    assert ncc > 0.95, ncc


def test_visual_words_join_a_strip_that_time_order_does_not(scene):
    """Two strips flown the same way: the last frame of the first and the first of the second are a strip length
    apart, so no temporal neighbour links them, and the second strip has no placement to look near. The bag of
    visual words proposes the frames that look alike, and every frame is placed where it was cut."""
    tex = scene[0]
    poses = _lawnmower(strips=2)
    poses[9:, 0] = poses[:9, 0]  # the second strip forward too
    poses[9:, 2] = poses[:9, 2]
    frames, T_true = _frames(tex, poses)
    res = build(len(frames), lambda k: frames[k], CFG, workers=1)
    assert res.info["links_by_kind"]["vocabulary"] > 0
    assert len(res.transforms) == len(frames)
    assert np.median(_placement_error(res, T_true)) < 0.5
    no_words = build(len(frames), lambda k: frames[k], MosaicConfig(**{**CFG.__dict__, "vocabulary_candidates": 0}),
                     workers=1)
    assert len(no_words.transforms) == 9 and "not linked" in no_words.skipped[12]
