"""A camera-only mosaic: features, the match graph, the global alignment, exposure, and the blended image.

`build` places the frames (no image is kept in memory but a 64-pixel thumbnail per frame); `render` draws the
placed frames into an output raster with the multi-band blender of meshing.blend. Frames are read through a
`load(k)` callable (the caller's image reader), so this module never sees a path.

Each output pixel takes its colour from the frame whose centre is nearest in that frame's own normalised
coordinates (the frame's sharpest, most evenly lit part); the blender hides the seams between these labels.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from mosaic import align, graph
from mosaic.config import MosaicConfig

logger = logging.getLogger(__name__)

THUMB_WIDTH_PX = 64
"""Width of the thumbnails of the flat field and the exposure gains."""


@dataclass
class Plan:
    """The seed's L x B layout: frames_per_strip (L) frames in each of `strips` (B) strips, alternate strips flown
    back (mirrored)."""

    frames_per_strip: int
    strips: int


@dataclass
class MosaicResult:
    n_frames: int
    size_wh: tuple[int, int]
    """Frame size (px)."""
    transforms: dict[int, np.ndarray]
    """Placed frames: 3x3 from centred frame pixels (undistorted when calibrated) into mosaic pixels."""
    links: list[graph.Link]
    skipped: dict[int, str]
    """Frames left out, with why (unreadable, other size, featureless, not linked to the largest group)."""
    gains: np.ndarray
    """(n_frames, C) exposure gain of every frame and channel (1 for frames not placed)."""
    flat_field: np.ndarray | None
    """(h, w, C) the mean frame at thumbnail size, normalised to mean 1 per channel, that every frame is divided by;
    None when off."""
    channels: int
    info: dict = field(default_factory=dict)

    @property
    def placed(self) -> np.ndarray:
        return np.array([k in self.transforms for k in range(self.n_frames)])

    def centres(self) -> np.ndarray:
        """(n, 2) frame centres in the mosaic (nan for frames not placed)."""
        out = np.full((self.n_frames, 2), np.nan)
        for k, T in self.transforms.items():
            out[k] = T[:2, 2] / T[2, 2]
        return out


def _as_channels(img: np.ndarray, channels: int) -> np.ndarray:
    img = np.asarray(img, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == channels:
        return img
    if channels == 3 and img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    return img.mean(axis=2, keepdims=True) if channels == 1 else img[..., :channels]


def _thumb(img: np.ndarray) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    t = cv2.resize(img, (THUMB_WIDTH_PX, max(2, round(h * THUMB_WIDTH_PX / w))), interpolation=cv2.INTER_AREA)
    return t.reshape(t.shape[:2] + (img.shape[2],))


def undistort(img: np.ndarray, camera) -> np.ndarray:
    """The pinhole image of the same K (cv2.undistort), or the image itself without a camera."""
    if camera is None:
        return img
    import cv2

    K, dist = camera
    out = cv2.undistort(img, K, dist)
    return out.reshape(img.shape)


def build(n_frames: int, load: Callable[[int], np.ndarray], cfg: MosaicConfig = MosaicConfig(), *,
          camera: tuple[np.ndarray, np.ndarray] | None = None, plan: Plan | None = None, workers: int = 2,
          progress: Callable[[str, int, int], None] | None = None) -> MosaicResult:
    """Place the frames of a mosaic.

    Args:
        load: frame k (in time order) as float32 in [0, 1], (H, W) or (H, W, 3); may raise SeafloorError for a bad
            frame, which is then skipped with its reason.
        camera: (K, distortion) of the camera, to undistort; None = the images are used as they are.
        plan: the L x B layout, for candidates between strips (otherwise from the placement built so far).
        workers: threads for features and matching (OpenCV and numpy release the GIL).
    """
    from core.errors import SeafloorError

    if n_frames < 2:
        raise ValueError(f"a mosaic needs at least 2 frames, got {n_frames}")
    t0 = time.perf_counter()
    feats: dict[int, graph.FrameFeatures] = {}
    thumbs: dict[int, np.ndarray] = {}
    skipped: dict[int, str] = {}
    first, k_first = None, 0
    for k_first in range(n_frames):  # the first readable frame sets the size and the channels
        try:
            raw = load(k_first)
        except SeafloorError as e:
            skipped[k_first] = f"unreadable: {e}"
            continue
        first = _as_channels(raw, 3 if np.ndim(raw) == 3 else 1)
        break
    if first is None:
        raise SeafloorError(f"mosaic: none of the {n_frames} frames could be read")
    channels = first.shape[2]
    size_wh = (first.shape[1], first.shape[0])

    def one(k):
        if k < k_first:
            return k, None, None, skipped[k]
        try:
            img = first if k == k_first else _as_channels(load(k), channels)
        except SeafloorError as e:
            return k, None, None, f"unreadable: {e}"
        if (img.shape[1], img.shape[0]) != size_wh:
            return k, None, None, f"size {img.shape[1]}x{img.shape[0]}, not the first frame's {size_wh[0]}x{size_wh[1]}"
        f = graph.frame_features(img if channels == 3 else img[..., 0], cfg, camera)
        if len(f.uv_px) < cfg.min_inliers:
            return k, None, None, f"featureless ({len(f.uv_px)} SIFT keypoints)"
        return k, f, _thumb(undistort(img, camera)), ""

    with ThreadPoolExecutor(max(1, workers)) as pool:
        for n, (k, f, th, why) in enumerate(pool.map(one, range(n_frames))):
            if f is None:
                skipped[k] = why
            else:
                feats[k], thumbs[k] = f, th
            if progress:
                progress("features", n + 1, n_frames)
    t_feat = time.perf_counter() - t0

    flat = None
    if cfg.flat_field and len(thumbs) >= 10:
        import cv2

        mean = np.mean(np.stack(list(thumbs.values())), axis=0)
        mean = cv2.GaussianBlur(mean, (0, 0), 2.0).reshape(mean.shape)
        flat = mean / np.maximum(mean.reshape(-1, channels).mean(0), 1e-6)
        flat = np.maximum(flat, 0.05)
        thumbs = {k: t / flat for k, t in thumbs.items()}

    links: list[graph.Link] = []
    tried: set[tuple[int, int]] = set()
    rejected: dict[str, int] = {}

    def try_pairs(pairs, kind, pool):
        pairs = [p for p in pairs if p not in tried and p[0] in feats and p[1] in feats]
        tried.update(pairs)
        res = pool.map(lambda p: graph.verify_pair(feats[p[0]], feats[p[1]], p[0], p[1], cfg, kind), pairs)
        n_new = 0
        for lk, why in res:
            if lk is None:
                key = why.split(":")[0]
                rejected[key] = rejected.get(key, 0) + 1
            else:
                links.append(lk)
                n_new += 1
        return n_new

    t1 = time.perf_counter()
    rounds = []
    with ThreadPoolExecutor(max(1, workers)) as pool:
        n_temporal = try_pairs(graph.temporal_pairs(n_frames, cfg.temporal_window), "temporal", pool)
        rounds.append({"kind": "temporal", "links": n_temporal})
        if plan is not None and cfg.cross_strip:
            n_plan = try_pairs(graph.plan_pairs(n_frames, plan.frames_per_strip, plan.strips, cfg), "overlap", pool)
            rounds.append({"kind": "plan", "links": n_plan})
        vocab = None
        T: dict[int, np.ndarray] = {}
        for rnd in range(max(1, cfg.rounds) if cfg.cross_strip else 0):
            comp = graph.components(n_frames, links)
            group = [k for k in feats if comp[k] == 0]
            anchor = min(group)
            T, _ = align.solve(group, links, anchor, "similarity" if cfg.model == "similarity" else "affine",
                               cfg.loss, cfg.loss_scale_px, frame_size_px=float(np.hypot(*size_wh)))
            n_ov = try_pairs(graph.overlap_pairs(T, size_wh, cfg, tried), "overlap", pool)
            n_voc = 0
            outside = [k for k in feats if comp[k] != 0]
            if outside and cfg.vocabulary_candidates > 0:
                if vocab is None:
                    order = sorted(feats)
                    vocab = graph.Vocabulary([feats[k].descriptors for k in order])
                    vocab_index = {k: n for n, k in enumerate(order)}
                    vocab_frames = np.array(order)
                pairs = []
                for k in outside:
                    sims = vocab.most_similar(vocab_index[k], np.arange(len(vocab_frames)), cfg.vocabulary_candidates,
                                              exclude=0)
                    for s in sims:
                        j = int(vocab_frames[s])
                        if j != k and abs(j - k) > cfg.temporal_window:
                            pairs.append((min(k, j), max(k, j)))
                n_voc = try_pairs(sorted(set(pairs)), "vocabulary", pool)
            rounds.append({"kind": f"round {rnd + 1}", "overlap_links": n_ov, "vocabulary_links": n_voc})
            if n_ov + n_voc == 0:
                break
    t_match = time.perf_counter() - t1

    t2 = time.perf_counter()
    comp = graph.components(n_frames, links)
    group = sorted(k for k in feats if comp[k] == 0)
    anchor = group[0]
    T, info = align.solve(group, links, anchor, cfg.model, cfg.loss, cfg.loss_scale_px,
                          frame_size_px=float(np.hypot(*size_wh)))
    for k in feats:
        if k not in T:
            skipped[k] = "not linked to the largest group of frames"
    t_solve = time.perf_counter() - t2

    gains = np.ones((n_frames, channels))
    t3 = time.perf_counter()
    if cfg.exposure:
        gains = _gains(T, links, thumbs, size_wh, n_frames, channels)
    t_gain = time.perf_counter() - t3
    info.update({"n_frames": n_frames, "placed": len(T), "skipped": len(skipped), "links": len(links),
                 "links_by_kind": {k: sum(lk.kind == k for lk in links) for k in ("temporal", "overlap", "vocabulary")},
                 "pairs_tried": len(tried), "rejected": dict(sorted(rejected.items(), key=lambda kv: -kv[1])),
                 "rounds": rounds, "anchor": anchor, "model": cfg.model,
                 "time_s": {"features": t_feat, "matching": t_match, "alignment": t_solve, "exposure": t_gain}})
    return MosaicResult(n_frames, size_wh, T, links, skipped, gains, flat, channels, info)


def _gains(T, links, thumbs, size_wh, n_frames, channels) -> np.ndarray:
    import cv2

    th_h, th_w = next(iter(thumbs.values())).shape[:2]
    f = size_wh[0] / th_w
    c_th = np.array([(th_w - 1) / 2, (th_h - 1) / 2])
    # thumbnail pixel -> centred frame pixel
    S = np.array([[f, 0, -f * c_th[0]], [0, f, -f * c_th[1]], [0, 0, 1.0]])
    S_inv = np.linalg.inv(S)
    overlaps = []
    for lk in links:
        if lk.i not in T or lk.j not in T:
            continue
        M = S_inv @ np.linalg.inv(T[lk.i]) @ T[lk.j] @ S  # thumb j -> thumb i
        warped = cv2.warpPerspective(thumbs[lk.j], M, (th_w, th_h), flags=cv2.INTER_LINEAR)
        valid = cv2.warpPerspective(np.ones((th_h, th_w), np.float32), M, (th_w, th_h), flags=cv2.INTER_NEAREST) > 0.5
        n = int(valid.sum())
        if n < 20:
            continue
        wi = thumbs[lk.i].reshape(th_h, th_w, channels)[valid]
        wj = warped.reshape(th_h, th_w, channels)[valid]
        overlaps.append((lk.i, lk.j, wi.mean(0), wj.mean(0), n))  # thumbnail pixels, as Brown and Lowe count
    return align.solve_gains(n_frames, overlaps)


# --- rendering ----------------------------------------------------------------------------------------------------

def frame_corners(size_wh: tuple[int, int]) -> np.ndarray:
    w, h = size_wh
    c = graph.centre_of(size_wh)
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float) - c


def output_frame(result: MosaicResult, to_plane: np.ndarray | None = None, max_px: int = 8000,
                 pixel_size: float | None = None) -> tuple[np.ndarray, tuple[int, int], dict]:
    """The map from mosaic pixels to output pixels and the output shape (h, w).

    to_plane: 3x3 from mosaic pixels into a metric plane (east, north) for a map (rows then run south); None = the
    mosaic's own pixels. pixel_size: output pixel in plane units (default: the mosaic's resolution, capped by max_px).
    Returns (mosaic -> output 3x3, (h, w), {"origin": (x0, y0) of the output's top-left corner in the plane,
    "pixel_size": ..., "north_up": bool}).
    """
    P = np.eye(3) if to_plane is None else np.asarray(to_plane, float)
    corners = np.concatenate([align.apply(P @ T, frame_corners(result.size_wh)) for T in result.transforms.values()])
    lo, hi = corners.min(0), corners.max(0)
    if pixel_size is None:
        native = np.mean([np.sqrt(abs(np.linalg.det((P @ T)[:2, :2]))) for T in result.transforms.values()])
        pixel_size = float(native)
    extent = (hi - lo) / pixel_size
    if extent.max() > max_px:
        pixel_size *= extent.max() / max_px
    w, h = int(np.ceil((hi[0] - lo[0]) / pixel_size)) + 1, int(np.ceil((hi[1] - lo[1]) / pixel_size)) + 1
    if to_plane is None:
        O = np.array([[1 / pixel_size, 0, -lo[0] / pixel_size], [0, 1 / pixel_size, -lo[1] / pixel_size], [0, 0, 1]])
        meta = {"origin": (float(lo[0]), float(lo[1])), "pixel_size": pixel_size, "north_up": False}
    else:  # columns east, rows south from the north-west corner
        O = np.array([[1 / pixel_size, 0, -lo[0] / pixel_size], [0, -1 / pixel_size, hi[1] / pixel_size], [0, 0, 1]])
        meta = {"origin": (float(lo[0]), float(hi[1])), "pixel_size": pixel_size, "north_up": True}
    return O @ P, (h, w), meta


def render(result: MosaicResult, load: Callable[[int], np.ndarray], mosaic_to_out: np.ndarray,
           shape: tuple[int, int], cfg: MosaicConfig = MosaicConfig(), camera=None,
           progress: Callable[[str, int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Draw the placed frames into an (h, w, C) float32 raster in [0, 1] with the multi-band blender.

    Returns (image, coverage (h, w) bool, {"time_s": ..., "frames": ...})."""
    import cv2

    from core.errors import SeafloorError
    from meshing.blend import MultibandBlender

    t0 = time.perf_counter()
    h, w = shape
    W, H = result.size_wh
    C = graph.centre_of(result.size_wh)
    centred = np.array([[1, 0, -C[0]], [0, 1, -C[1]], [0, 0, 1.0]])  # frame pixel -> centred
    order = sorted(result.transforms)
    # the frame each output pixel is taken from: nearest centre in the frame's own normalised coordinates,
    # computed from a quarter-size distance image of the frame
    q = 4
    ys, xs = np.mgrid[0:H // q, 0:W // q].astype(np.float32)
    small_to_full = np.array([[q, 0, (q - 1) / 2], [0, q, (q - 1) / 2], [0, 0, 1.0]])
    dist_small = np.hypot((xs * q + (q - 1) / 2 - C[0]) / (W / 2), (ys * q + (q - 1) / 2 - C[1]) / (H / 2))
    dist_small = dist_small.astype(np.float32)
    best = np.full((h, w), np.inf, np.float32)
    label = np.full((h, w), -1, np.int32)
    crops = {}
    for k in order:
        M = mosaic_to_out @ result.transforms[k]
        cor = align.apply(M, frame_corners(result.size_wh))
        x0, y0 = np.maximum(np.floor(cor.min(0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(cor.max(0)).astype(int) + 1, [w, h])
        if x1 <= x0 or y1 <= y0:
            continue
        shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
        crops[k] = (x0, y0, x1, y1, shift @ M)
        d = cv2.warpPerspective(dist_small, shift @ M @ centred @ small_to_full, (x1 - x0, y1 - y0),
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=1e9)
        sub_b, sub_l = best[y0:y1, x0:x1], label[y0:y1, x0:x1]
        better = d < sub_b
        sub_b[better] = d[better]
        sub_l[better] = k
    levels = max(1, int(cfg.blend_levels))
    blender = MultibandBlender((h, w), result.channels, levels) if levels > 1 else None
    canvas = None if levels > 1 else np.zeros((h, w, result.channels), np.float32)
    flat_full = None
    n_drawn = 0
    for n, k in enumerate(order):
        if progress:
            progress("render", n + 1, len(order))
        if k not in crops:
            continue
        x0, y0, x1, y1, M = crops[k]
        mask = (label[y0:y1, x0:x1] == k)
        if not mask.any():
            continue
        try:
            img = _as_channels(load(k), result.channels)
        except SeafloorError as e:
            logger.warning("mosaic: frame %d could not be read again (%s); left out of the image", k, e)
            continue
        img = undistort(img, camera).reshape(H, W, result.channels)
        if result.flat_field is not None:
            if flat_full is None:
                flat_full = cv2.resize(result.flat_field, (W, H), interpolation=cv2.INTER_LINEAR).reshape(
                    H, W, result.channels)
            img = img / flat_full
        img = img * result.gains[k][None, None, :].astype(np.float32)
        Mk = M @ centred
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(img, Mk, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        warped = warped.reshape(size[1], size[0], result.channels)
        valid = cv2.warpPerspective(np.ones((H, W), np.uint8), Mk, size, flags=cv2.INTER_NEAREST) > 0
        if blender is not None:
            blender.add(warped, mask.astype(np.float32), valid, offset=(y0, x0))
        else:
            canvas[y0:y1, x0:x1][mask & valid] = warped[mask & valid]
        n_drawn += 1
    if blender is not None:
        out, cov = blender.result()
        cov &= label >= 0
    else:
        out, cov = canvas, label >= 0
    out = np.clip(out, 0.0, 1.0)
    out[~cov] = 0
    return out, cov, {"time_s": time.perf_counter() - t0, "frames": n_drawn}
