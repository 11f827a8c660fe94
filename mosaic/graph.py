"""The match graph of a mosaic: SIFT per frame, verified links between frames, and which pairs to try.

A link is a pair of frames whose SIFT matches (stereo.matching: Lowe ratio, mutual nearest neighbours) survive a
RANSAC homography (the seafloor seen from above is close to a plane, so the homography is the verification that
holds for any camera tilt; the alignment then fits the chosen per-frame model to the inliers). Pairs are tried:
* between temporal neighbours (each frame with the next `temporal_window`);
* between frames whose footprints overlap in the placement built so far (neighbouring strips, crossings), or in the
  seed's L x B layout when the plan is given;
* for frames outside the largest connected group, with the most similar frames by a bag of visual words (no
  placement needed).
Coordinates are full-resolution frame pixels (undistorted when a calibration is given) relative to the frame's
centre.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mosaic.config import MosaicConfig
from stereo.config import FeatureConfig
from stereo.features import Features, extract
from stereo.matching import match_descriptors

logger = logging.getLogger(__name__)


@dataclass
class FrameFeatures:
    uv_px: np.ndarray
    """(N, 2) keypoints in full-resolution frame pixels relative to the frame centre (undistorted if calibrated)."""
    descriptors: np.ndarray
    """(N, 128) float32 SIFT."""
    scale: float
    """Feature image size / frame size."""


@dataclass
class Link:
    i: int
    j: int
    uv_i: np.ndarray
    """(K, 2) inlier points in frame i (centred full-resolution pixels)."""
    uv_j: np.ndarray
    """(K, 2) the same points in frame j."""
    n_matches: int
    n_inliers: int
    kind: str
    """"temporal", "overlap" (placement or plan) or "vocabulary"."""


def feature_config(cfg: MosaicConfig) -> FeatureConfig:
    return FeatureConfig(max_width_px=cfg.feature_width_px, n_features=cfg.n_features)


def frame_features(image: np.ndarray, cfg: MosaicConfig, camera: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> FrameFeatures:
    """SIFT of one frame (stereo.features.extract) in centred full-resolution pixels.

    camera: (K (3, 3), distortion (5,)) to undistort the keypoints into the pinhole image of the same K."""
    f: Features = extract(image, feature_config(cfg))
    uv = f.uv_full_px()
    if camera is not None and len(uv):
        import cv2

        K, dist = camera
        uv = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    h, w = image.shape[:2]
    return FrameFeatures(uv - centre_of((w, h)), f.descriptors, f.scale)


def centre_of(size_wh: tuple[int, int]) -> np.ndarray:
    return np.array([(size_wh[0] - 1) / 2.0, (size_wh[1] - 1) / 2.0])


def spread_subset(uv: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Indices of at most n of the points spread over the area they cover (one per grid cell first)."""
    if len(uv) <= n:
        return np.arange(len(uv))
    side = int(np.ceil(np.sqrt(n)))
    lo, hi = uv.min(0), uv.max(0) + 1e-9
    cell = np.minimum(((uv - lo) / (hi - lo) * side).astype(int), side - 1)
    cid = cell[:, 0] * side + cell[:, 1]
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(uv))
    _, first = np.unique(cid[order], return_index=True)
    pick = list(order[first])
    if len(pick) < n:
        rest = np.setdiff1d(order, pick, assume_unique=False)
        pick += list(rest[:n - len(pick)])
    return np.sort(np.asarray(pick[:n]))


def verify_pair(fi: FrameFeatures, fj: FrameFeatures, i: int, j: int, cfg: MosaicConfig, kind: str
                ) -> tuple[Link | None, str]:
    """Match two frames and verify the matches with a RANSAC homography; (link or None, why not)."""
    import cv2

    ia, ib, _ = match_descriptors(fi.descriptors, fj.descriptors, cfg.ratio, True)
    if len(ia) < cfg.min_inliers:
        return None, f"too few matches: {len(ia)} < {cfg.min_inliers}"
    p, q = fi.uv_px[ia], fj.uv_px[ib]
    thr = cfg.ransac_px / max(fi.scale, 1e-6)
    H, inl = cv2.findHomography(p, q, cv2.RANSAC, thr, maxIters=2000, confidence=0.999)
    if H is None:
        return None, "no homography"
    inl = inl.ravel().astype(bool)
    n = int(inl.sum())
    if n < cfg.min_inliers or n < cfg.min_inlier_share * len(ia):
        return None, f"too few inliers: {n} of {len(ia)} matches"
    A = H[:2, :2] / H[2, 2]
    det = float(np.linalg.det(A))
    # a seafloor frame seen from about the same height: no mirror, no collapse, scale within a factor of 2
    if not 0.25 < det < 4.0:
        return None, f"implausible homography: area ratio {det:.2f}"
    keep = np.flatnonzero(inl)
    keep = keep[spread_subset(p[keep], cfg.points_per_link, seed=i * 100003 + j)]
    return Link(i, j, p[keep], q[keep], len(ia), n, kind), ""


# --- which pairs to try -----------------------------------------------------------------------------------------

def temporal_pairs(n: int, window: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + max(1, window)))]


def footprint_overlap(T: dict[int, np.ndarray], size_wh: tuple[int, int], i: int, j: int) -> float:
    """Overlap share of frames i and j from their placements (3x3, centred frame pixels -> mosaic): the centre of j
    in i's frame, as two frames of the same size offset by that much (rotation ignored)."""
    Ti_inv = np.linalg.inv(T[i])
    c = Ti_inv @ T[j] @ np.array([0.0, 0.0, 1.0])
    dx, dy = c[:2] / c[2]
    w, h = size_wh
    return max(0.0, 1 - abs(dx) / w) * max(0.0, 1 - abs(dy) / h)


def overlap_pairs(T: dict[int, np.ndarray], size_wh: tuple[int, int], cfg: MosaicConfig,
                  tried: set[tuple[int, int]]) -> list[tuple[int, int]]:
    """Non-neighbour pairs whose footprints overlap by candidate_overlap in the placement T, best first per frame."""
    idx = np.array(sorted(T))
    if len(idx) < 2:
        return []
    centres = np.array([T[k][:2, 2] / T[k][2, 2] for k in idx])
    scale = np.sqrt(np.abs(np.linalg.det(np.array([T[k][:2, :2] for k in idx])))).mean()
    reach = 1.2 * scale * float(np.hypot(*size_wh))
    from scipy.spatial import cKDTree

    tree = cKDTree(centres)
    out: dict[tuple[int, int], float] = {}
    for a, nbrs in enumerate(tree.query_ball_point(centres, reach)):
        i = int(idx[a])
        cands = []
        for b in nbrs:
            j = int(idx[b])
            if j - i <= cfg.temporal_window:  # each pair once; temporal neighbours are tried anyway
                continue
            ov = footprint_overlap(T, size_wh, i, j)
            if ov >= cfg.candidate_overlap and (i, j) not in tried:
                cands.append((ov, j))
        for ov, j in sorted(cands, reverse=True)[:cfg.max_candidates]:
            out[(i, j)] = ov
    return sorted(out)


def plan_layout(n: int, frames_per_strip: int, strips: int) -> np.ndarray:
    """(n, 2) grid positions (along, across) of the seed's L x B layout: strip s = k // L, alternate strips flown
    back (mirrored), so frame k of an odd strip sits at along = L - 1 - k % L."""
    k = np.arange(n)
    s = k // frames_per_strip
    p = k % frames_per_strip
    along = np.where(s % 2 == 1, frames_per_strip - 1 - p, p)
    if s.max(initial=0) >= strips:
        logger.warning("plan: %d frames are more than %d strips of %d; the rest form extra strips", n, strips,
                       frames_per_strip)
    return np.column_stack([along, s]).astype(float)


def plan_pairs(n: int, frames_per_strip: int, strips: int, cfg: MosaicConfig) -> list[tuple[int, int]]:
    """Pairs of frames in neighbouring strips of the plan within one frame of each other along the strip."""
    grid = plan_layout(n, frames_per_strip, strips)
    out = []
    for i in range(n):
        for j in range(i + cfg.temporal_window + 1, n):
            if abs(grid[j, 1] - grid[i, 1]) == 1 and abs(grid[j, 0] - grid[i, 0]) <= 1:
                out.append((i, j))
    return out


class Vocabulary:
    """A small bag of visual words (k-means of RootSIFT) with tf-idf weights: frames that look alike without any
    placement (Sivic and Zisserman 2003)."""

    def __init__(self, descriptors: list[np.ndarray], words: int = 128, per_frame: int = 200, seed: int = 0):
        import cv2

        rng = np.random.default_rng(seed)
        sample = [d[rng.choice(len(d), min(per_frame, len(d)), replace=False)] for d in descriptors if len(d)]
        data = _root_sift(np.concatenate(sample)) if sample else np.zeros((0, 128), np.float32)
        k = int(min(words, max(1, len(data) // 20)))
        self.words = np.zeros((0, 128), np.float32)
        if len(data) >= k >= 2:
            cv2.setRNGSeed(seed)
            crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-3)
            _, _, self.words = cv2.kmeans(data, k, None, crit, 1, cv2.KMEANS_PP_CENTERS)
        hist = np.stack([self._counts(d) for d in descriptors]) if descriptors else np.zeros((0, 1))
        df = (hist > 0).sum(0)
        self.idf = np.log((len(descriptors) + 1) / (df + 1))
        self.vectors = self._normalise(hist)

    def _counts(self, d: np.ndarray) -> np.ndarray:
        if len(self.words) == 0 or len(d) == 0:
            return np.zeros(max(1, len(self.words)))
        x = _root_sift(d)
        d2 = (x * x).sum(1)[:, None] + (self.words * self.words).sum(1)[None, :] - 2 * x @ self.words.T
        return np.bincount(np.argmin(d2, 1), minlength=len(self.words)).astype(float)

    def _normalise(self, hist: np.ndarray) -> np.ndarray:
        v = hist * self.idf[None, :]
        return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)

    def most_similar(self, i: int, among: np.ndarray, k: int, exclude: int = 0) -> list[int]:
        """The k frames of `among` most similar to frame i, leaving out those within `exclude` of it in time."""
        among = np.asarray([a for a in among if abs(int(a) - i) > exclude])
        if len(among) == 0 or k <= 0:
            return []
        sim = self.vectors[among] @ self.vectors[i]
        return [int(a) for a in among[np.argsort(-sim)[:k]]]


def _root_sift(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, np.float32)
    d = d / np.maximum(np.abs(d).sum(1, keepdims=True), 1e-12)
    return np.sqrt(d).astype(np.float32)


def components(n: int, links: list[Link]) -> np.ndarray:
    """Connected group of every frame (0 = the largest); frames without links form their own groups."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if not links:
        return np.arange(n)
    a = np.array([[lk.i, lk.j] for lk in links])
    g = coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    sizes = np.bincount(lab)
    rank = np.empty_like(sizes)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(len(sizes))
    return rank[lab]
