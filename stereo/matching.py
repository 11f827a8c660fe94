"""Descriptor matching: Lowe ratio and mutual (left-right) checks, optionally restricted to a candidate mask such as
the epipolar band of a rectified stereo pair."""

from __future__ import annotations

import numpy as np

from stereo.config import MatchingConfig
from stereo.rectify import Rectification


def _sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


def match_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8, mutual: bool = True,
                      mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-neighbour matches from a to b.

    Args:
        desc_a, desc_b: (Na, D), (Nb, D) descriptors.
        mask: optional (Na, Nb) bool, True where a pair may match (candidates); the ratio test compares the two best
            candidates only.
    Returns:
        (idx_a, idx_b, dist): matched indices (M,) and descriptor distances (M,).
    """
    na, nb = len(desc_a), len(desc_b)
    empty = (np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    if na == 0 or nb == 0:
        return empty
    d2 = _sq_dists(desc_a, desc_b)
    if mask is not None:
        d2[~mask] = np.inf
    if nb >= 2:
        part = np.argpartition(d2, 1, axis=1)[:, :2]
        rows = np.arange(na)
        d_first = d2[rows, part[:, 0]]
        d_second = d2[rows, part[:, 1]]
        swap = d_second < d_first
        best = np.where(swap, part[:, 1], part[:, 0])
        d_best = np.minimum(d_first, d_second)
        d_next = np.maximum(d_first, d_second)
    else:
        best = np.zeros(na, int)
        d_best = d2[:, 0]
        d_next = np.full(na, np.inf)
    ok = np.isfinite(d_best) & (d_best < (ratio ** 2) * d_next)
    if mutual:
        back = np.argmin(d2, axis=0)
        ok &= back[best] == np.arange(na)
    ia = np.nonzero(ok)[0]
    ib = best[ia]
    return ia, ib, np.sqrt(d_best[ia])


def epipolar_mask(uv_rect_left: np.ndarray, uv_rect_right: np.ndarray, cfg: MatchingConfig) -> np.ndarray:
    """(Nl, Nr) True where a right keypoint is in the left keypoint's epipolar band with a valid disparity."""
    dv = np.abs(uv_rect_left[:, 1][:, None] - uv_rect_right[:, 1][None, :])
    disp = uv_rect_left[:, 0][:, None] - uv_rect_right[:, 0][None, :]
    return (dv <= cfg.epipolar_band_px) & (disp >= cfg.min_disparity_px) & (disp <= cfg.max_disparity_px)


def match_stereo(uv_left_px: np.ndarray, desc_left: np.ndarray, uv_right_px: np.ndarray, desc_right: np.ndarray,
                 rect: Rectification, cfg: MatchingConfig = MatchingConfig()
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stereo matches of one pair in its epipolar band.

    Args:
        uv_left_px, uv_right_px: keypoints in the original (distorted) images at the rectification's scale.
        rect: rectification of the calibration at that scale.
    Returns:
        (idx_left, idx_right, uv_rect_left (M, 2), uv_rect_right (M, 2)).
    """
    rl = rect.rectify_points(uv_left_px, "left")
    rr = rect.rectify_points(uv_right_px, "right")
    if len(rl) == 0 or len(rr) == 0:
        z = np.zeros(0, int)
        return z, z, np.zeros((0, 2)), np.zeros((0, 2))
    il, ir, _ = match_descriptors(desc_left, desc_right, cfg.ratio, cfg.mutual, epipolar_mask(rl, rr, cfg))
    return il, ir, rl[il], rr[ir]
