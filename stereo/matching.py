"""Descriptor matching: Lowe ratio and mutual (left-right) checks, optionally restricted to a candidate mask such as
the epipolar band of a rectified stereo pair."""

from __future__ import annotations

import numpy as np

from stereo.config import MatchingConfig
from stereo.rectify import Rectification


def _sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import cv2

    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    # cv2.gemm: for these large products (thousands by thousands) it beats numpy with one BLAS thread, which Dask
    # workers have (the small blocks of match_banded are the other way round; docs/performance.md). The norms are
    # added in place (no N x M temporaries).
    d = cv2.gemm(a, b, -2.0, None, 0.0, flags=cv2.GEMM_2_T)
    d += (a * a).sum(1)[:, None]
    d += (b * b).sum(1)[None, :]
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
    rows = np.arange(na)
    # argmin / min along contiguous rows and a plain column min: argpartition and argmin(axis=0) are much slower
    best = np.argmin(d2, axis=1)
    d_best = d2[rows, best].copy()
    col_min = d2.min(axis=0) if mutual else None
    if nb >= 2:
        d2[rows, best] = np.inf
        d_next = d2.min(axis=1)
        d2[rows, best] = d_best
    else:
        d_next = np.full(na, np.inf)
    ok = np.isfinite(d_best) & (d_best < (ratio ** 2) * d_next)
    if mutual:
        ok &= d_best <= col_min[best]
    ia = np.nonzero(ok)[0]
    ib = best[ia]
    return ia, ib, np.sqrt(d_best[ia])


def match_candidates(desc_a: np.ndarray, desc_b: np.ndarray, cand_a: np.ndarray, cand_b: np.ndarray,
                     ratio: float = 0.8, mutual: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Ratio + mutual matching over given candidate pairs (cand_a[k], cand_b[k]) only, e.g. those that a predicted
    motion brings close together: match_descriptors(..., mask) at the cost of the candidates alone.

    Returns:
        (idx_a, idx_b) of the matches, sorted by idx_a.
    """
    cand_a, cand_b = np.asarray(cand_a, np.int64), np.asarray(cand_b, np.int64)
    if len(cand_a) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    diff = np.asarray(desc_a, np.float32)[cand_a] - np.asarray(desc_b, np.float32)[cand_b]
    d2 = np.einsum("ij,ij->i", diff, diff)
    # per a: its candidates by distance; the first is its best, the second the ratio test's rival
    order = np.lexsort((d2, cand_a))
    a_s, b_s, d_s = cand_a[order], cand_b[order], d2[order]
    starts = np.flatnonzero(np.r_[True, a_s[1:] != a_s[:-1]])
    ends = np.r_[starts[1:], len(a_s)]
    d_next = np.where(ends - starts > 1, d_s[np.minimum(starts + 1, len(a_s) - 1)], np.inf)
    ok = d_s[starts] < ratio ** 2 * d_next
    ia, ib = a_s[starts][ok], b_s[starts][ok]
    if mutual and len(ia):
        # per b: the a nearest to it among all of its candidates must be this one
        order_b = np.lexsort((d2, cand_b))
        first_b = np.r_[True, cand_b[order_b][1:] != cand_b[order_b][:-1]]
        best_a = np.full(int(cand_b.max()) + 1, -1)
        best_a[cand_b[order_b][first_b]] = cand_a[order_b][first_b]
        keep = best_a[ib] == ia
        ia, ib = ia[keep], ib[keep]
    return ia, ib


def epipolar_mask(uv_rect_left: np.ndarray, uv_rect_right: np.ndarray, cfg: MatchingConfig) -> np.ndarray:
    """(Nl, Nr) True where a right keypoint is in the left keypoint's epipolar band with a valid disparity."""
    dv = np.abs(uv_rect_left[:, 1][:, None] - uv_rect_right[:, 1][None, :])
    disp = uv_rect_left[:, 0][:, None] - uv_rect_right[:, 0][None, :]
    return (dv <= cfg.epipolar_band_px) & (disp >= cfg.min_disparity_px) & (disp <= cfg.max_disparity_px)


def match_banded(uv_rect_left: np.ndarray, desc_left: np.ndarray, uv_rect_right: np.ndarray,
                 desc_right: np.ndarray, cfg: MatchingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ratio + mutual matching restricted to the epipolar band, in row blocks (never the full Nl x Nr matrix).

    Same result as match_descriptors(..., mask=epipolar_mask(...)), without the distances outside the band.
    """
    import cv2

    nl, nr = len(uv_rect_left), len(uv_rect_right)
    if nl == 0 or nr == 0:
        return np.zeros(0, int), np.zeros(0, int)
    dl = np.asarray(desc_left, np.float32)
    dr = np.asarray(desc_right, np.float32)
    nl2 = (dl * dl).sum(1)
    nr2 = (dr * dr).sum(1)
    vl, vr = uv_rect_left[:, 1], uv_rect_right[:, 1]
    order_r = np.argsort(vr, kind="stable")
    vr_sorted = vr[order_r]
    band = cfg.epipolar_band_px
    block = max(8.0, 4 * band)
    best_l = np.full(nl, -1)
    d1 = np.full(nl, np.inf, np.float32)
    d2 = np.full(nl, np.inf, np.float32)
    best_r_d = np.full(nr, np.inf, np.float32)
    best_r = np.full(nr, -1)
    v0 = float(vl.min())
    bins = np.floor((vl - v0) / block).astype(int)
    order_l = np.argsort(bins, kind="stable")
    splits = np.flatnonzero(np.diff(bins[order_l])) + 1
    for li in np.split(order_l, splits):
        b = bins[li[0]]
        lo = np.searchsorted(vr_sorted, v0 + b * block - band, "left")
        hi = np.searchsorted(vr_sorted, v0 + (b + 1) * block + band, "right")
        if hi <= lo:
            continue
        ri = order_r[lo:hi]
        # numpy, not cv2.gemm, for these small blocks (tens by tens): cv2.gemm's per-call cost after SIFT has run
        # dwarfs the product, with one BLAS thread as Dask workers have. For the large products of _sq_dists it is the
        # other way round (docs/performance.md).
        D = nl2[li][:, None] + nr2[ri][None, :] - 2.0 * (dl[li] @ dr[ri].T)
        disp = uv_rect_left[li, 0][:, None] - uv_rect_right[ri, 0][None, :]
        ok = (np.abs(vl[li][:, None] - vr[ri][None, :]) <= band) & (disp >= cfg.min_disparity_px) \
            & (disp <= cfg.max_disparity_px)
        D = np.where(ok, np.maximum(D, 0), np.inf).astype(np.float32)
        if D.shape[1] >= 2:
            part = np.partition(D, 1, axis=1)
            d1[li], d2[li] = part[:, 0], part[:, 1]
        else:
            d1[li] = D[:, 0]
        best_l[li] = ri[np.argmin(D, axis=1)]
        cmin = D.min(axis=0)
        carg = li[np.argmin(D, axis=0)]
        better = cmin < best_r_d[ri]
        best_r_d[ri[better]] = cmin[better]
        best_r[ri[better]] = carg[better]
    ok = np.isfinite(d1) & (d1 < (cfg.ratio ** 2) * d2)
    if cfg.mutual:
        ok &= best_r[np.maximum(best_l, 0)] == np.arange(nl)
    il = np.nonzero(ok)[0]
    return il, best_l[il]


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
    il, ir = match_banded(rl, desc_left, rr, desc_right, cfg)
    return il, ir, rl[il], rr[ir]


def global_disparity_px(rect_left: np.ndarray, rect_right: np.ndarray) -> float:
    """The dominant horizontal shift from the left to the right rectified image (phase correlation), px >= 0.

    A seafloor pair is close to one plane, so this is every point's disparity to within the Lucas-Kanade pyramid's
    reach; 0 where the correlation finds nothing (the pyramid then searches from zero disparity).
    """
    import cv2

    a, b = np.float32(rect_left), np.float32(rect_right)
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, _), response = cv2.phaseCorrelate(a, b, win)
    return float(-dx) if np.isfinite(dx) and dx < 0 and response > 0.02 else 0.0


def track_stereo(rect_left: np.ndarray, rect_right: np.ndarray, uv_rect_left: np.ndarray, cfg: MatchingConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Left keypoints tracked into the rectified right image by pyramidal Lucas-Kanade.

    A track is kept when it converges both ways (forward-backward error <= lk_max_fb_px), stays in the epipolar band
    and has a disparity in [min_disparity_px, max_disparity_px].

    Args:
        rect_left, rect_right: the rectified uint8 detector images of the pair.
        uv_rect_left: (N, 2) keypoints in the rectified left image.
    Returns:
        (idx (M,) into uv_rect_left, uv_rect_right (M, 2)).
    """
    import cv2

    p0 = np.ascontiguousarray(uv_rect_left, np.float32).reshape(-1, 1, 2)
    if len(p0) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    guess = p0.copy()
    guess[..., 0] -= global_disparity_px(rect_left, rect_right)
    win = (cfg.lk_window_px, cfg.lk_window_px)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.lk_iterations, 0.01)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(rect_left, rect_right, p0, guess, winSize=win, maxLevel=cfg.lk_levels,
                                          criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    # back from where it landed, seeded at the start: a small pyramid is enough to confirm a converged track
    back, st2, _ = cv2.calcOpticalFlowPyrLK(rect_right, rect_left, p1, p0.copy(), winSize=win, maxLevel=1,
                                            criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    p0, p1, back = p0[:, 0].astype(float), p1[:, 0].astype(float), back[:, 0].astype(float)
    disp = p0[:, 0] - p1[:, 0]
    h, w = rect_right.shape[:2]
    ok = (st1[:, 0] == 1) & (st2[:, 0] == 1) & np.isfinite(p1).all(1) \
        & (np.linalg.norm(back - p0, axis=1) <= cfg.lk_max_fb_px) \
        & (np.abs(p1[:, 1] - p0[:, 1]) <= cfg.epipolar_band_px) \
        & (disp >= cfg.min_disparity_px) & (disp <= cfg.max_disparity_px) \
        & (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    idx = np.nonzero(ok)[0]
    return idx, p1[idx]
