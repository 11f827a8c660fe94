"""NavConfig: the `nav` section of the processing config (dead reckoning, the factor graph, metrics)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class NavConfig:
    # --- sensor noise (1 sigma) ---
    dvl_velocity_sigma_mps: float = 0.003
    """White noise of one DVL bottom-track velocity sample, per body axis."""
    dvl_rate_hz: float = 5.0
    """Nominal DVL ping rate (its white noise is integrated over 1/rate per sample)."""
    depth_sigma_m: float = 0.02
    """Pressure-depth noise."""
    roll_pitch_sigma_deg: float = 0.3
    """Noise of roll and pitch readings."""
    heading_sigma_deg: float = 1.0
    """Noise of one heading reading (white part); a constant bias is modelled separately."""
    heading_bias_sigma_deg: float = 2.0
    """Prior uncertainty of a constant compass heading bias (used in DR covariances and, if estimated, as a prior)."""
    estimate_heading_bias: bool = True
    """Estimate the compass heading bias in the SLAM graph (observable with USBL or loop closures)."""
    heading_bias_interval_s: float = 60.0
    """One bias node per this many seconds, tied by a random walk (a compass deviation that changes with heading
    and time); 0 = one constant bias for the whole dive."""
    heading_bias_step_sigma_deg: float = 2.0
    """Random-walk step of the heading bias between consecutive bias nodes."""
    odometry_rotation_sigma_deg: float = 2.0
    """Loose relative-rotation noise of the odometry factors; absolute orientation comes from the attitude factors."""
    dvl_scale_sigma: float = 0.003
    """Uncertainty of the DVL velocity scale factor (0.003 = 0.3 %)."""
    odometry_velocity_floor_mps: float = 0.01
    """Extra velocity noise of the graph's odometry (m/s, integrated over each step): the rotational lever-arm term
    and attitude-rate errors in turns, which white DVL noise does not cover."""
    dvl_dropout_sigma_mps: float = 0.1
    """Velocity uncertainty while a DVL dropout is bridged."""
    usbl_range_sigma_m: float = 5.0
    """USBL slant-range noise along the line of sight from the ship (Williams et al. 2010)."""
    usbl_bearing_sigma_deg: float = 5.0
    """USBL bearing noise (horizontal, across the line of sight)."""
    usbl_sigma_m: float = 5.0
    """Isotropic USBL noise used when a fix has no ship position or range."""
    usbl_max_range_m: float = 4000.0
    """USBL fixes with a larger slant range (or horizontal offset from the ship) are impossible: dropped, counted."""
    gps_sigma_m: float = 3.0
    """GPS horizontal noise at the surface."""
    gps_max_depth_m: float = 0.5
    """GPS fixes are used only while the vehicle is shallower than this."""

    # --- dead reckoning ---
    dvl_max_gap_s: float = 5.0
    """A DVL gap longer than this is a dropout: bridged at the last good velocity and reported."""
    start_at: Literal["first_fix", "origin"] = "first_fix"
    """Where dead reckoning starts: the first USBL/GPS fix (median of the first few) or the dive origin (0, 0)."""

    # --- graph ---
    usbl_mode: Literal["all", "descent_ascent", "none"] = "all"
    """Which USBL fixes the nav-only SLAM uses: all, only those before the first / after the last image, or none.
    With fixes only at the ends, the dead reckoning's heading-dependent compass error goes unchecked over the survey
    and its covariance does not cover it, so the loop-closure proposals search the wrong places on long dives
    (docs/navigation.md, "USBL modes")."""
    robust_kernel: Literal["huber", "cauchy", "geman_mcclure"] = "cauchy"
    """M-estimator of the USBL and loop-closure factors."""
    robust_k: float = 3.0
    """M-estimator threshold, in sigmas of the whitened residual."""
    outlier_chi2_quantile: float = 0.999
    """A USBL fix or loop closure whose squared Mahalanobis residual exceeds this chi2 quantile is an outlier; the
    final solve drops it."""
    max_pose_gap_s: float = 5.0
    """Intermediate poses are added where consecutive image pairs (or USBL/GPS fixes outside the image span) are
    further apart than this."""
    solver: Literal["lm", "isam2"] = "lm"
    """Batch Levenberg-Marquardt or incremental iSAM2."""
    isam2_batch_poses: int = 200
    """iSAM2: poses (with their factors) added per update."""
    python_factors: bool = False
    """Use the Python CustomFactors for depth, USBL and GPS (exact lever arms) instead of their C++ equivalents
    (lever arm rotated once by the measured attitude); much slower inside Levenberg-Marquardt, since every
    linearisation calls back into Python (docs/performance.md)."""
    max_iterations: int = 50
    """Levenberg-Marquardt iteration limit."""
    relative_error_tol: float = 1e-3
    """Levenberg-Marquardt stops when the cost falls by less than this fraction in an iteration (the last 1e-3 of
    the cost moves poses by far less than their uncertainty: a tighter tolerance gives the same ATE and flags on the
    4-hour benchmark, only later; tighter tolerances mostly chase lambda)."""
    robust_max_iterations: int = 5
    """Iteration limit of the robust solve that only has to separate the outliers (the final solve converges)."""
    compute_covariances: bool = True
    """Recover the marginal covariance of every pose (bulk, from the Bayes tree)."""
    posterior_samples: int = 64
    """With the covariances, draw this many samples of the joint posterior (Trajectory.samples): loop-closure
    proposals take the relative uncertainty of two poses far apart in time from them, which the marginals cannot
    give (0: none; proposals then add the two marginals, which overstates it once loops have closed)."""

    # --- metrics ---
    rpe_distance_m: float = 10.0
    """Travel distance of the relative pose error."""
    crossover_radius_m: float = 1.0
    """Two poses closer than this in truth (or in the estimate) and far apart in time make a crossover."""
