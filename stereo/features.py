"""SIFT keypoints and descriptors (OpenCV), extracted at a reduced resolution (680 px wide by default)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo.config import FeatureConfig
from stereo.preprocess import full_scale


@dataclass
class Features:
    uv_px: np.ndarray  # (N, 2) float64 keypoint positions at feature scale (pixel centres at integers)
    descriptors: np.ndarray  # (N, 128) float32
    scale: float  # feature image size / original image size
    size_px: np.ndarray | None = None  # (N,) keypoint diameter at feature scale

    def __len__(self) -> int:
        return len(self.uv_px)

    def uv_full_px(self) -> np.ndarray:
        """Keypoint positions in the original, full-resolution image."""
        return (self.uv_px + 0.5) / self.scale - 0.5


def feature_scale(width_px: int, cfg: FeatureConfig) -> float:
    return min(1.0, cfg.max_width_px / float(width_px)) if cfg.max_width_px > 0 else 1.0


def to_detector_image(image: np.ndarray, scale: float, cfg: FeatureConfig, gain: float = 1.0) -> np.ndarray:
    """Float [0, 1] (grey or RGB) or uint8/uint16 -> the uint8 grey image SIFT sees, resized by `scale` and
    multiplied by `gain` (a dark frame's, stereo.frames.assess)."""
    import cv2

    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)  # 0.299 R + 0.587 G + 0.114 B
    # Resize before quantising: one pass over the full image, and the averaging keeps sub-level precision
    if scale != 1.0:
        h, w = img.shape
        img = cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    if img.dtype != np.uint8 or gain != 1.0:
        if img.dtype in (np.uint8, np.uint16):
            full = full_scale(img.dtype)
        else:
            top = float(img.max()) if img.size else 0.0
            full = 1.0 if top <= 1.5 else (65535.0 if top > 255 else 255.0)  # floats in 0..1, 0..255 or 0..65535
        img = cv2.convertScaleAbs(img, alpha=255.0 * gain / full)  # rounds and saturates to 0..255
    if cfg.clahe_clip > 0:
        img = cv2.createCLAHE(clipLimit=cfg.clahe_clip, tileGridSize=(8, 8)).apply(img)
    return img


def keypoint_positions(kps) -> np.ndarray:
    """(N, 2) float64 positions of OpenCV keypoints; (0, 2) for none (KeyPoint_convert gives an empty tuple)."""
    import cv2

    return cv2.KeyPoint_convert(kps).astype(np.float64).reshape(-1, 2) if len(kps) else np.zeros((0, 2))


def spread_keypoints(kps, n: int, bucket_px: float) -> list:
    """At most n keypoints spread over square buckets of bucket_px: every bucket's strongest first, then every
    bucket's second strongest, and so on (ties by response), so that texture-poor buckets keep what they have."""
    if len(kps) <= n:
        return list(kps)
    uv = keypoint_positions(kps)
    response = np.array([k.response for k in kps], dtype=np.float64)
    cell = np.floor(uv / bucket_px).astype(np.int64)
    cell_id = cell[:, 0] * 100003 + cell[:, 1]
    order = np.lexsort((-response, cell_id))  # by bucket, strongest first within it
    sorted_id = cell_id[order]
    first = np.r_[0, np.flatnonzero(np.diff(sorted_id)) + 1]
    rank = np.empty(len(kps), np.int64)
    rank[order] = np.arange(len(kps)) - np.repeat(first, np.diff(np.r_[first, len(kps)]))
    keep = np.lexsort((-response, rank))[:n]
    return [kps[i] for i in np.sort(keep)]


def extract(image: np.ndarray, cfg: FeatureConfig = FeatureConfig(), scale: float | None = None) -> Features:
    """SIFT features of one image.

    Args:
        image: (H, W) or (H, W, 3), float in [0, 1] or uint8/uint16, original resolution.
        scale: resize factor; default from cfg.max_width_px.
    """
    if scale is None:
        scale = feature_scale(image.shape[1], cfg)
    return detect(to_detector_image(image, scale, cfg), cfg, scale)


def detect(img: np.ndarray, cfg: FeatureConfig, scale: float) -> Features:
    """SIFT features of a detector image (to_detector_image) made at `scale`."""
    import cv2

    kps = detect_keypoints(img, cfg)
    if kps is not None:
        return describe(img, kps, cfg, scale)
    sift = cv2.SIFT_create(nfeatures=cfg.n_features, contrastThreshold=cfg.contrast_threshold)
    kps, desc = sift.detectAndCompute(img, None)
    return _features(kps, desc, scale)


def detect_keypoints(img: np.ndarray, cfg: FeatureConfig) -> list | None:
    """The SIFT keypoints of a detector image, spread over buckets (cfg.bucket_px), without descriptors: those cost
    a third of a pair's time, and `describe` can then be given only the keypoints that are kept. None where the
    config keeps OpenCV's own n strongest (no buckets): `detect` does that in one pass."""
    import cv2

    if not (cfg.bucket_px > 0 and cfg.n_features > 0):
        return None
    # OpenCV keeps the n strongest responses of the whole image, which leaves darker or blander parts (the edge
    # of the light cone) nearly empty and the mesh full of holes there; detect all, keep n spread evenly.
    sift = cv2.SIFT_create(nfeatures=0, contrastThreshold=cfg.contrast_threshold)
    return spread_keypoints(sift.detect(img, None), cfg.n_features, cfg.bucket_px)


def describe(img: np.ndarray, kps: list, cfg: FeatureConfig, scale: float) -> Features:
    """SIFT descriptors of given keypoints (from `detect_keypoints` on the same image). A keypoint's descriptor
    does not depend on which others are passed with it: OpenCV builds the scale space down to the finest octave
    and up to the coarsest among them, and samples each keypoint at its own octave and layer."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=0, contrastThreshold=cfg.contrast_threshold)
    kps, desc = sift.compute(img, list(kps)) if len(kps) else ((), None)
    return _features(kps, desc, scale)


def _features(kps, desc, scale: float) -> Features:
    if desc is None or len(kps) == 0:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), scale, np.zeros(0))
    uv = keypoint_positions(kps)
    size = np.array([k.size for k in kps], dtype=np.float64)
    # RootSIFT-free plain SIFT: the contract stores OpenCV's descriptors as float32
    return Features(uv, desc.astype(np.float32), scale, size)
