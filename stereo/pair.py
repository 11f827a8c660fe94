"""One stereo pair end to end: SIFT on the left image, its keypoints tracked into the rectified right image by
Lucas-Kanade (or SIFT on both and epipolar-band matching), triangulation.

The result carries exactly the per-pair product's fields (products/stereo/pairs/<left_stem>.npz, docs/stereo.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.camera import StereoCalibration
from stereo.config import StereoConfig
from stereo.features import (describe, detect, detect_keypoints, extract, feature_scale, keypoint_positions,
                             to_detector_image)
from stereo.frames import assess
from stereo.matching import match_stereo, track_stereo
from stereo.rectify import Rectification, rectify
from stereo.triangulation import triangulate_rectified


@dataclass
class StereoPoints:
    points_cam_m: np.ndarray  # (N, 3) left camera frame (original, unrectified), m
    points_cov_m2: np.ndarray  # (N, 3, 3)
    uv_left_px: np.ndarray  # (N, 2) full-resolution original (distorted) left image
    descriptors: np.ndarray  # (N, 128) float32, SIFT of the left keypoint
    stamp_s: float
    feature_scale: float
    uv_rect_left_px: np.ndarray | None = None  # (N, 2) rectified left, at feature scale (bundle adjustment)
    uv_rect_right_px: np.ndarray | None = None  # (N, 2) rectified right, at feature scale
    n_left: int = 0  # keypoints found in each image
    n_right: int = 0
    skip_reason: str = ""  # why the pair gave no points ("" for a pair that was used)

    def __len__(self) -> int:
        return len(self.points_cam_m)

    @classmethod
    def skipped(cls, reason: str, stamp_s: float, feature_scale: float, n_left: int = 0,
                n_right: int = 0) -> "StereoPoints":
        """A pair that cannot be used: no points, and the reason, so that every later stage passes over it."""
        z2, z3 = np.zeros((0, 2)), np.zeros((0, 3))
        return cls(z3, np.zeros((0, 3, 3)), z2, np.zeros((0, 128), np.float32), float(stamp_s), float(feature_scale),
                   z2.copy(), z2.copy(), int(n_left), int(n_right), reason or "skipped")

    def to_arrays(self) -> dict[str, np.ndarray]:
        d = {"points_cam_m": self.points_cam_m, "points_cov_m2": self.points_cov_m2, "uv_left_px": self.uv_left_px,
             "descriptors": self.descriptors, "stamp_s": np.float64(self.stamp_s),
             "feature_scale": np.float64(self.feature_scale), "n_left": np.int64(self.n_left),
             "n_right": np.int64(self.n_right)}
        if self.skip_reason:
            d["skip_reason"] = np.str_(self.skip_reason)
        if self.uv_rect_left_px is not None:
            d["uv_rect_left_px"] = self.uv_rect_left_px
            d["uv_rect_right_px"] = self.uv_rect_right_px
        return d

    @classmethod
    def from_arrays(cls, z) -> "StereoPoints":
        return cls(np.asarray(z["points_cam_m"], float), np.asarray(z["points_cov_m2"], float),
                   np.asarray(z["uv_left_px"], float), np.asarray(z["descriptors"], np.float32),
                   float(z["stamp_s"]), float(z["feature_scale"]),
                   np.asarray(z["uv_rect_left_px"], float) if "uv_rect_left_px" in z else None,
                   np.asarray(z["uv_rect_right_px"], float) if "uv_rect_right_px" in z else None,
                   int(z["n_left"]) if "n_left" in z else 0, int(z["n_right"]) if "n_right" in z else 0,
                   str(z["skip_reason"]) if "skip_reason" in z else "")


def feature_rectification(calib: StereoCalibration, cfg: StereoConfig) -> tuple[float, Rectification]:
    """The feature scale and the rectification of the calibration scaled to it."""
    s = feature_scale(calib.image_size[0], cfg.features)
    return s, rectify(calib.scaled(s) if s != 1.0 else calib, cfg.calibration.rectify_alpha)


def pair_problem(left: np.ndarray, right: np.ndarray, calib: StereoCalibration,
                 cfg: StereoConfig = StereoConfig()) -> tuple[str, tuple[float, float]]:
    """Why a pair of original images cannot be used ("" when it can), and the detector gains of its two frames:
    the left's brightens a dark frame (stereo.frames.assess), the right's brings the right frame to the left's
    mean. Lucas-Kanade tracking assumes the brightness of a point is the same in both images, which two cameras
    rarely give (a colour camera behind a Bayer filter beside a mono one: a third darker on the ACFR rig); tracked
    without it, a third fewer points survive and their depth errors double."""
    w, h = calib.image_size
    for name, img in (("left", left), ("right", right)):
        if img.shape[1] != w or img.shape[0] != h:
            return f"{name} image is {img.shape[1]}x{img.shape[0]} px, the calibration is for {w}x{h}", (1.0, 1.0)
    q = [assess(img, cfg.frames) for img in (left, right)]
    for name, qk in zip(("left", "right"), q):
        if not qk.ok:
            return f"{name} {qk.reason}", (1.0, 1.0)
    ratio = float(np.clip(q[0].mean / max(q[1].mean, 1e-9), 1 / cfg.frames.dark_gain_max, cfg.frames.dark_gain_max))
    return "", (q[0].gain, q[0].gain * ratio)


def process_pair(left: np.ndarray, right: np.ndarray, calib: StereoCalibration, cfg: StereoConfig = StereoConfig(),
                 stamp_s: float = 0.0, rect: Rectification | None = None,
                 gains: tuple[float, float] = (1.0, 1.0)) -> StereoPoints:
    """Features, stereo matches and triangulated points of one pair of original (unrectified) images.

    gains: the detector gains of the two frames (pair_problem). A pair with fewer than cfg.frames.min_points points
    comes back `skipped` with its reason."""
    if left.shape[1] != calib.image_size[0] or left.shape[0] != calib.image_size[1]:
        raise ValueError(f"left image is {left.shape[1]}x{left.shape[0]}, the calibration is for "
                         f"{calib.image_size[0]}x{calib.image_size[1]}")
    if rect is None:
        s, rect = feature_rectification(calib, cfg)
    else:
        s = rect.calib.image_size[0] / calib.image_size[0]
    if cfg.matching.method == "lk":
        img_l = to_detector_image(left, s, cfg.features, gains[0])
        kps = detect_keypoints(img_l, cfg.features)
        fl = detect(img_l, cfg.features, s) if kps is None else None
        uv = fl.uv_px if fl is not None else keypoint_positions(kps)
        n_left = len(uv)
        rect_l, rect_r = rect.rectify_images(img_l, to_detector_image(right, s, cfg.features, gains[1]))
        rl_all = rect.rectify_points(uv, "left") if len(uv) else np.zeros((0, 2))
        il, rr = track_stereo(rect_l, rect_r, rl_all, cfg.matching)
        rl, n_right = rl_all[il], len(il)
    elif cfg.matching.method == "sift":
        fl = extract(left, cfg.features, s)
        fr = extract(right, cfg.features, s)
        il, ir, rl, rr = match_stereo(fl.uv_px, fl.descriptors, fr.uv_px, fr.descriptors, rect, cfg.matching)
        n_left, n_right = len(fl), len(fr)
    else:
        raise ValueError(f"stereo.matching.method = {cfg.matching.method!r}: expected 'lk' or 'sift'")
    pts, cov = triangulate_rectified(rl, rr, rect, cfg.matching.sigma_px)
    z = pts[:, 2] if len(pts) else np.zeros(0)
    ok = np.isfinite(z) & (z >= cfg.matching.min_depth_m) & (z <= cfg.matching.max_depth_m)
    if ok.sum() < cfg.frames.min_points:
        return StereoPoints.skipped(f"too few stereo points ({int(ok.sum())} of {n_left} keypoints, fewer than "
                                    f"stereo.frames.min_points = {cfg.frames.min_points}): featureless, blurred or "
                                    "mismatched", stamp_s, s, n_left, n_right)
    il = il[ok]
    if fl is None:
        # descriptors only for the keypoints that became points (93 % of them); each is the one it would be among
        # all the keypoints
        fl = describe(img_l, [kps[k] for k in il], cfg.features, s)
        if len(fl) != len(il):
            raise RuntimeError(f"SIFT described {len(fl)} of {len(il)} keypoints")
        il = np.arange(len(il))
    return StereoPoints(pts[ok], cov[ok], fl.uv_full_px()[il], fl.descriptors[il], float(stamp_s), s, rl[ok], rr[ok],
                        n_left, n_right)
