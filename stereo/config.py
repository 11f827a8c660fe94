"""Typed configuration of the stereo stages (section `stereo` of the pipeline Config)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class CalibrationConfig:
    pattern_cols: int = 9
    """Inner corners of the chessboard along its rows."""
    pattern_rows: int = 6
    """Inner corners of the chessboard along its columns."""
    square_size_m: float = 0.025
    """Edge of one chessboard square."""
    max_view_rms_px: float = 1.0
    """Views whose stereo reprojection RMS exceeds this (and 3x the median) are rejected and the calibration redone."""
    fix_k3: bool = True
    """Keep k3 = 0 (a 4-parameter radial/tangential model); enough for most AUV lenses and more stable."""
    rectify_alpha: float = 0.0
    """Free scaling of the rectified images (cv2.stereoRectify alpha): 0 keeps only valid pixels, 1 keeps all."""


@dataclass(frozen=True)
class FeatureConfig:
    max_width_px: int = 680
    """Features are extracted on images downscaled to at most this width (1360 -> 680: scale 0.5)."""
    n_features: int = 3000
    """Most SIFT keypoints per image (0: unlimited). Lucas-Kanade stereo keeps about 93 % of them (survey pairs:
    2,790 points of 3,000), more than SIFT matching kept of 4,000 (2,650); 4,000 would give 3,700 points, and loop
    closures and neighbour links, whose matching grows with the square of the points, would take twice as long."""
    bucket_px: float = 40.0
    """The n_features keypoints are spread over square buckets of this size (at feature scale): each bucket's
    strongest first, then each one's second strongest, ...; 0 keeps OpenCV's n strongest of the whole image."""
    contrast_threshold: float = 0.02
    """SIFT contrast threshold (OpenCV default 0.04; lower finds more features on low-contrast seafloor)."""
    clahe_clip: float = 2.0
    """CLAHE contrast limit applied before SIFT (0: off); evens out the light cone for the detector."""


@dataclass(frozen=True)
class MatchingConfig:
    method: str = "lk"
    """How the right image's correspondences are found: "lk" tracks the left SIFT keypoints into the rectified right
    image with pyramidal Lucas-Kanade (the ACFR pipeline's way, Johnson-Roberson et al. 2010; no SIFT on the right
    image, which halves the cost of a pair); "sift" extracts SIFT on the right image too and matches descriptors in
    the epipolar band."""
    lk_window_px: int = 11
    """Lucas-Kanade window (square, at feature scale)."""
    lk_levels: int = 3
    """Pyramid levels above the base image: about +-window/2 * 2^levels px of disparity around the initial guess."""
    lk_iterations: int = 20
    """Most Lucas-Kanade iterations per level."""
    lk_max_fb_px: float = 0.5
    """A track is kept only when tracking it back into the left image lands within this of where it started."""
    epipolar_band_px: float = 2.0
    """Largest |v_left - v_right| of a stereo match in rectified coordinates, at feature scale."""
    min_disparity_px: float = 1.0
    """Smallest rectified disparity at feature scale (points beyond are too far to be useful)."""
    max_disparity_px: float = 400.0
    """Largest rectified disparity at feature scale."""
    ratio: float = 0.8
    """Lowe ratio test: best / second-best descriptor distance among the candidates."""
    mutual: bool = True
    """Keep only mutual (left-right consistent) best matches."""
    sigma_px: float = 0.5
    """Standard deviation of a keypoint position at feature scale; sets the point covariances."""
    min_depth_m: float = 0.2
    """Triangulated points closer than this are dropped."""
    max_depth_m: float = 20.0
    """Triangulated points further than this are dropped."""


@dataclass(frozen=True)
class RelativePoseConfig:
    ratio: float = 0.8
    """Lowe ratio test for matches between the left images of two pairs."""
    prefilter_step: int = 4
    """Pair i's descriptors are first matched 1 in this many; with fewer than prefilter_min_matches matches the
    hypothesis is rejected without the full matching (1 disables)."""
    prefilter_min_matches: int = 10
    """Matches the 1/prefilter_step sample needs. Unrelated images give about 0.7 % of the sampled descriptors by
    chance (4-5 of 650); every accepted closure of the demo and survey dives had at least 22."""
    guide_sigma: float = 4.0
    """When the 1/prefilter_step sample's matches agree on a pose (RANSAC), the full matching compares descriptors
    only between points that this pose brings within guide_sigma of each other in pair i's camera (a few candidates
    each instead of all of pair j's points); 0 matches all against all. The estimate is still made from the matches
    alone, as without the guide."""
    guide_floor_rad: float = 0.002
    """Direction uncertainty of a guided match besides its stereo depth noise (keypoint position, sample pose)."""
    ransac_iterations: int = 500
    """RANSAC iterations (3-point Kabsch hypotheses)."""
    ransac_threshold_sigma: float = 3.0
    """A correspondence is an inlier when its Mahalanobis residual (point covariances) is below this."""
    ransac_threshold_floor_m: float = 0.005
    """Lower bound on the metric inlier threshold, for points with optimistic covariances."""
    min_inliers: int = 20
    """Fewest inliers to accept a relative pose."""
    min_inlier_ratio: float = 0.2
    """Fewest inliers as a fraction of the matches."""
    min_spread_m: float = 0.05
    """Inliers must spread at least this much (second principal axis, 1 sigma) to constrain rotation."""
    max_rms_sigma: float = 2.0
    """Accepted only when the refined inlier residual RMS (Mahalanobis, per coordinate) is below this."""
    max_rotation_sigma_deg: float = 0.3
    """Rejected as weak geometry when the estimate's largest rotation standard deviation exceeds this."""
    max_translation_sigma_m: float = 0.015
    """Rejected as weak geometry when the estimate's largest translation standard deviation exceeds this."""
    min_sigma_rot_deg: float = 0.02
    """Floor added to the estimate's rotation standard deviation (errors the point covariances do not model)."""
    min_sigma_m: float = 0.001
    """Floor added to the estimate's translation standard deviation."""
    huber_sigma: float = 2.5
    """Scale of the redescending (Geman-McClure) M-estimator in the refinement, in Mahalanobis units."""
    refine_iterations: int = 15
    """Gauss-Newton / IRLS iterations of the refinement."""
    seed: int = 0
    """RANSAC random seed (results are reproducible)."""


@dataclass(frozen=True)
class LoopConfig:
    min_index_gap: int = 10
    """Pairs closer than this in sequence are neighbours, not loop-closure candidates."""
    footprint_overlap: float = 0.4
    """Candidate when the footprints' centres are closer than (1 - overlap) x footprint width (plus uncertainty)."""
    gate_sigma: float = 3.0
    """Mahalanobis gate on the footprint separation given the trajectory's position covariances."""
    max_candidates_per_pair: int = 3
    """At most this many candidates per pair and iteration (the nearest ones)."""
    max_iterations: int = 4
    """Propose / verify / optimise rounds at most (stops earlier when no new closure is accepted)."""
    prior_gate_sigma: float = 5.0
    """A verified pose must agree with the trajectory's prediction within this Mahalanobis distance."""
    visual_odometry: bool = True
    """Also add the relative poses of consecutive pairs (visual odometry, Mahon et al. 2008) to the pose graph:
    without them, the poses between crossovers rest on the dead reckoning's drift alone. The bundle adjustment
    reuses them as its first neighbour links."""


@dataclass(frozen=True)
class BundleConfig:
    enabled: bool = True
    """Refine the SLAM trajectory by stereo bundle adjustment over SIFT feature tracks."""
    sigma_px: float = 0.7
    """Stereo measurement noise (rectified pixels at feature scale); with estimate_sigma only the pilot's start."""
    estimate_sigma: bool = True
    """Read the stereo noise from the dive (stereo.bundle.estimate_sigma_px: the residual scale of a pilot bundle
    over sigma_pilot_pairs pairs) instead of taking sigma_px: it sets how the stereo weighs against the
    navigation, and follows the images (340x256 synthetic images: 0.13 px, where 0.7 made the bundle worse than
    its start)."""
    sigma_pilot_pairs: int = 100
    """Consecutive pairs in the middle of the dive that the pilot solve of estimate_sigma adjusts."""
    huber_k: float = 1.345
    """Huber threshold of the projection factors (in sigmas)."""
    max_landmarks: int = 200000
    """Most landmarks in one solve (tracks beyond are dropped, longest first kept); bounds memory. A dive adjusted in
    windows keeps as many per pair: max_landmarks x pairs / window_pairs over the dive."""
    min_track_length: int = 2
    """Fewest pairs a track must be seen in."""
    max_iterations: int = 30
    """Levenberg-Marquardt iterations."""
    relative_error_tol: float = 1e-3
    """Levenberg-Marquardt stops when an iteration lowers the error by less than this fraction. On the demo dive 1e-3
    stops after less than half the iterations of 1e-6 with the same aligned ATE (docs/performance.md)."""
    lambda_min: float = 1e-3
    """Least Levenberg-Marquardt damping. With less, GTSAM's Cholesky finds the bundle's linear systems
    indeterminate, so after every accepted step LM would first try lambda/10, fail and solve again; with this floor
    it takes the same steps to the same poses, to the bit, without the failed solves."""
    neighbour_links: int = 1
    """Each pair's features are matched to those of this many following pairs (with the loop closures, the links
    that make the tracks). On the demo dive 1 gives nearly the aligned ATE of 2 in clearly less of the stage's time
    (docs/performance.md); tracks still run through k, k+1, k+2 by way of the chain."""
    nav_prior_scale: float = 10.0
    """Standard deviations of the per-pose navigation priors (the SLAM marginals) are multiplied by this: the
    marginals of one graph are correlated, so used as independent priors they would count the navigation N times;
    10 keeps the georeferencing while the stereo tracks set the local geometry (synthetic survey: aligned ATE
    8.4 mm pose graph -> 6.0 mm at 1, 1.8 mm at 10, 1.9 mm at 100)."""
    window_pairs: int = 1500
    """A dive of more pairs than this is adjusted in overlapping windows of this many consecutive pairs, each with
    the poses around it held (stereo.bundle.bundle_adjust_windows), so that memory and the time of one solve follow
    the window, not the dive; 0 = always the whole problem. Dives up to this size (the tiny, demo and survey
    presets) are solved whole, as before."""
    overlap_pairs: int = 300
    """Pairs shared by consecutive windows (each pose is taken from the window where it lies deepest inside)."""
    window_sweeps: int = 1
    """Passes over the windows: the first holds what a window shares with the windows before it and frees the later
    poses its tracks reach under the SLAM start's priors; later ones hold both sides at the last pass's solution
    (block Gauss-Seidel; on a synthetic survey a second pass changed the ATE by under 1 %)."""


@dataclass(frozen=True)
class FrameConfig:
    """Which frames are fit for stereo: a pair that fails is skipped with its reason (counted in the reports)."""

    min_contrast: float = 0.02
    """Blank frames: the spread between the 0.5th and 99.5th intensity percentiles, as a share of full scale, below
    which nothing can be matched (lens cap, water column, strobe misfire)."""
    dark_gain_max: float = 16.0
    """Dark frames (descent, ascent, a weak strobe) are brightened for the detector until their 99.5th percentile
    reaches a quarter of full scale, by at most this gain (SIFT's contrast threshold is absolute)."""
    max_saturated_share: float = 0.5
    """Over-exposed frames: more than this share of pixels at full scale."""
    min_points: int = 20
    """A pair with fewer triangulated points than this is skipped (blurred, featureless or mismatched)."""


@dataclass(frozen=True)
class StereoConfig:
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    """Chessboard calibration (`seafloor calibrate`)."""
    frames: FrameConfig = field(default_factory=FrameConfig)
    """Frame quality checks before and after stereo."""
    features: FeatureConfig = field(default_factory=FeatureConfig)
    """SIFT feature extraction."""
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    """Stereo matching in the epipolar band and triangulation."""
    relative_pose: RelativePoseConfig = field(default_factory=RelativePoseConfig)
    """6-DOF relative pose between two stereo pairs."""
    loops: LoopConfig = field(default_factory=LoopConfig)
    """Loop-closure proposal and the propose / verify / optimise loop."""
    bundle: BundleConfig = field(default_factory=BundleConfig)
    """Stereo bundle adjustment (the refined trajectory nav/slam.tum)."""
    colour_model_images: int = 200
    """Images sampled evenly over the dive to learn the colour model."""
    colour_correction: str = "range"
    """"range": the colour model divides each pixel by the lighting at its own range to the seabed (from the pair's
    stereo points; the flat seabed at the DVL altitude where a pixel has none) and its place in the image (strobe
    pattern, vignetting), so the colours are proportional to the albedo; "altitude": the per-image altitude
    attenuation and per-pixel mean/variance normalisation (stereo.preprocess.ColourModel)."""
