"""Typed configuration of camera-only mosaicking (section `mosaic` of the pipeline Config, and `seafloor mosaic`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class MosaicConfig:
    """The `mosaic.*` settings: features, which frames are matched, the global alignment, exposure and blending."""

    navigation_unreliable: bool = False
    """Mark the dive's navigation as unusable, so `seafloor process` builds the camera-only mosaic (it is built
    anyway when the dive has no navigation)."""
    model: Literal["similarity", "affine", "homography"] = "similarity"
    """Transform of each frame into the mosaic: similarity (4 parameters: a camera looking straight down at a constant
    altitude), affine (6) or homography (8: tilted views of a plane)."""
    feature_width_px: int = 340
    """Frames are resized to at most this width for SIFT (half of 680x512): on the mosaic preset the error against
    the truth was the same as at 400 px with 1500 keypoints (0.21 % of the extent), at half the time per frame."""
    n_features: int = 800
    """SIFT keypoints kept per frame, spread over the frame (stereo.features.spread_keypoints)."""
    ratio: float = 0.8
    """Lowe ratio test of the descriptor matches (mutual nearest neighbours as well)."""
    ransac_px: float = 3.0
    """RANSAC inlier threshold of the geometric verification (homography), at the feature scale."""
    min_inliers: int = 20
    """A pair of frames is linked when at least this many matches survive the verification."""
    min_inlier_share: float = 0.15
    """... and they are at least this share of the ratio-test matches (repetitive texture gives many weak ones)."""
    temporal_window: int = 3
    """Each frame is matched with the next this many frames in time order."""
    cross_strip: bool = True
    """Look for links between frames that are not temporal neighbours (neighbouring strips, crossings): the loops
    they close keep drift from accumulating along strips."""
    candidate_overlap: float = 0.3
    """A non-neighbour pair is tried when its footprints in the mosaic built so far overlap by at least this share of
    a frame's area (from the plan's layout instead with --plan)."""
    max_candidates: int = 6
    """At most this many non-neighbour candidates per frame, nearest first."""
    vocabulary_candidates: int = 3
    """Per frame not linked to the largest connected group, this many most similar frames by a bag of visual words
    (no placement needed) are tried as well; 0 = off."""
    rounds: int = 2
    """Rounds of (candidates from the placement, match, solve): the second finds links the first placement missed."""
    points_per_link: int = 60
    """Inlier correspondences kept per link for the global alignment (spread over the overlap)."""
    loss: Literal["linear", "huber", "soft_l1", "cauchy"] = "huber"
    """Robust loss of the global least squares (scipy's names). A convex one (huber, soft_l1): with a redescending
    loss (cauchy) shrinking every frame but the anchor towards a point costs less than it should, and on the 153
    frames of the mosaic preset the solution collapsed to one frame's size."""
    loss_scale_px: float = 2.0
    """Residual (feature-scale pixels) where the robust loss starts to down-weight."""
    exposure: bool = True
    """Solve one gain per frame and channel so that overlapping frames agree (Brown and Lowe 2007)."""
    flat_field: bool = True
    """Divide every frame by the mean frame (the lighting cone and vignetting that all frames share), when there
    are at least 10 frames."""
    blend_levels: int = 5
    """Levels of the multi-band blender (meshing.blend); 1 = labels only, no blending."""
    max_mosaic_px: int = 8000
    """Longest side of the mosaic image; the mosaic is scaled down to it (never up)."""
    tiled_tiff_px: int = 4096
    """Mosaics with a longer side than this are written as a tiled TIFF instead of a PNG."""
