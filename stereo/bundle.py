"""Stereo bundle adjustment in GTSAM over SIFT feature tracks, initialised by the SLAM and kept georeferenced.

* Tracks: the inlier correspondences of every verified relative pose (loop closures and neighbouring pairs) are
  joined into tracks of (pair, feature) observations (connected components, scipy.sparse.csgraph); a track seen
  twice in one pair is dropped.
* Factors: one GenericStereoFactor3D per observation, StereoPoint2(u_left, u_right, v) in RECTIFIED coordinates at
  feature scale, Cal3_S2Stereo of the rectified rig, and body_P_sensor = cam_T_rect, so that the pose variables stay
  world_T_cam of the original left camera. Huber-robust.
* Navigation: the navigation keeps the solution metric-georeferenced: a prior on every pose from the SLAM
  trajectory and its marginal covariance (times `nav_prior_scale`), or the caller's own navigation factors.
* Memory: at most `max_landmarks` tracks (the longest) in one solve, so its size is bounded whatever the dive length;
  a dive adjusted in windows keeps as many per pair over the whole dive (max_landmarks x pairs / window_pairs).
* Partitioned (`window_pairs` > 0 and a dive longer than a window): overlapping windows of consecutive pairs, solved
  in time order by block Gauss-Seidel with fixed separators (`bundle_adjust_windows`). A window's free variables are
  its own poses (with the navigation nodes between them), the heading-bias nodes its factors touch and the landmarks
  its pairs see. What its factors share with the solved past (the poses of earlier legs that a track reaches, as at
  a loop closure across the survey; the node just before the window) enters held at that solution. The poses of
  later windows that its tracks reach enter free, each under a prior from the SLAM start, which already holds the
  loop closures, and its covariance (x `nav_prior_scale`): the navigation of the unsolved future, condensed. Each
  pose is taken from the window where it lies deepest inside. This is the local bundle adjustment with fixed poses of
  Mouragnon et al. (2006, "Real time localization and 3D reconstruction", CVPR), over the submaps in time order of
  Ni, Steedly and Dellaert (2007, "Tectonic SAM", ICCV) but with one sweep instead of their global alignment: memory
  and the cost of one solve scale with the window, not the dive.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.trajectory import Trajectory
from stereo.config import BundleConfig
from stereo.pair import StereoPoints
from stereo.rectify import Rectification

logger = logging.getLogger(__name__)


@dataclass
class Link:
    """Corresponding features of two pairs (indices into their StereoPoints)."""

    i: int
    j: int
    idx_i: np.ndarray
    idx_j: np.ndarray


@dataclass
class NavFactors:
    """The navigation graph's own factors, kept in the bundle (rather than priors from its solution).

    graph: its factors; values: initial values of all its variables (poses at every node, biases);
    pose_key(k): the key of the body pose at pair k's time; body_T_cam: the left camera on that body.
    """

    graph: object  # gtsam.NonlinearFactorGraph
    values: object  # gtsam.Values
    pose_key: Callable[[int], int]
    body_T_cam: np.ndarray


@dataclass
class BundleResult:
    trajectory: Trajectory
    n_tracks: int
    n_observations: int
    initial_error: float
    final_error: float
    iterations: int
    timings_s: dict = field(default_factory=dict)  # tracks, graph, optimise
    windows: list[dict] = field(default_factory=list)  # partitioned: one dict per window (its pairs, its sizes)
    sigma_px: float = float("nan")  # the stereo noise the factors were weighted with
    residual_sigma_px: float = float("nan")  # the robust residual scale at the solution (solved whole)
    sigma_pilot: dict = field(default_factory=dict)  # with cfg.estimate_sigma: the pilot solve that set sigma_px


@dataclass
class Tracks:
    """Tracks as flat arrays: track t's observations are (pair[k], feature[k]) for k in starts[t]:ends[t], sorted."""

    pair: np.ndarray  # (n_obs,) int64
    feature: np.ndarray  # (n_obs,) int64
    starts: np.ndarray  # (n_tracks,) int64
    ends: np.ndarray  # (n_tracks,) int64

    def __len__(self) -> int:
        return len(self.starts)

    def observations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(track, pair, feature) of every observation, in track order."""
        lengths = self.ends - self.starts
        idx = np.repeat(self.starts - np.r_[0, np.cumsum(lengths)[:-1]], lengths) + np.arange(lengths.sum())
        return np.repeat(np.arange(len(self)), lengths), self.pair[idx], self.feature[idx]


def window_landmarks(cfg: BundleConfig, n_pairs: int) -> int:
    """The most tracks a dive of n_pairs keeps: cfg.max_landmarks for a whole solve; in windows, as many per pair
    as one window's max_landmarks (the solves then stay near max_landmarks each)."""
    if cfg.window_pairs <= 0 or n_pairs <= cfg.window_pairs:
        return cfg.max_landmarks
    return int(round(cfg.max_landmarks * n_pairs / cfg.window_pairs))


def track_arrays(links: Sequence[Link], min_length: int = 2, max_tracks: int | None = None) -> Tracks:
    """Connected components of (pair, feature) observations over the links (scipy.sparse.csgraph), each track its
    observations sorted; tracks with a pair twice are dropped.

    max_tracks: keep at most this many, longest first; ties in a seeded random order, so that the cut thins the
    tracks of its length evenly over the dive instead of keeping those of the first pairs (which left the last
    ones of a survey with few)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    links = [ln for ln in links if len(ln.idx_i)]
    if not links:
        empty = np.zeros(0, np.int64)
        return Tracks(empty, empty, empty, empty)
    # one int64 key per observation: pair in the high 32 bits, feature in the low
    a = np.concatenate([(np.int64(ln.i) << 32) + np.asarray(ln.idx_i, np.int64) for ln in links])
    b = np.concatenate([(np.int64(ln.j) << 32) + np.asarray(ln.idx_j, np.int64) for ln in links])
    keys, node = np.unique(np.concatenate([a, b]), return_inverse=True)
    node = node.reshape(-1)
    n, m = len(keys), len(a)
    _, label = connected_components(coo_matrix((np.ones(m, np.int8), (node[:m], node[m:])), shape=(n, n)),
                                    directed=False)
    pair, feat = keys >> 32, keys & 0xFFFFFFFF
    order = np.lexsort((feat, pair, label))
    lab, pair, feat = label[order], pair[order], feat[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    ends = np.r_[starts[1:], len(lab)]
    twice = np.zeros(lab.max() + 1, bool)
    twice[lab[1:][(lab[1:] == lab[:-1]) & (pair[1:] == pair[:-1])]] = True
    keep = (ends - starts >= min_length) & ~twice[lab[starts]]
    starts, ends = starts[keep], ends[keep]
    if max_tracks is not None and len(starts) > max_tracks:
        order = np.random.default_rng(0).permutation(len(starts))
        order = order[np.argsort(-(ends - starts)[order], kind="stable")][:max_tracks]
        starts, ends = starts[order], ends[order]
    return Tracks(pair, feat, starts, ends)


def build_tracks(links: Sequence[Link], min_length: int = 2, max_tracks: int | None = None
                 ) -> list[list[tuple[int, int]]]:
    """`track_arrays` as lists of (pair, feature) observations."""
    t = track_arrays(links, min_length, max_tracks)
    pairs_l, feats_l = t.pair.tolist(), t.feature.tolist()
    return [list(zip(pairs_l[s:e], feats_l[s:e])) for s, e in zip(t.starts.tolist(), t.ends.tolist())]


def _prior_noise(cov: np.ndarray | None, scale: float):
    import gtsam

    if cov is None:
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01] * 3 + [0.05] * 3) * scale)
    c = 0.5 * (cov + cov.T) * scale ** 2 + np.eye(6) * 1e-12
    return gtsam.noiseModel.Gaussian.Covariance(c)


def _observations(initial: Trajectory, pairs: Callable[[int], StereoPoints], tracks: Tracks):
    """(track, pair, uv left, uv right, each landmark's start): every observation's measurement, gathered pair by
    pair, and each landmark at the mean of its observations' points under `initial`."""
    track, pair, feat = tracks.observations()
    cache: dict[int, StereoPoints] = {p: pairs(p) for p in np.unique(pair).tolist()}
    n_obs = len(track)
    uvl, uvr, pts_w = np.empty((n_obs, 2)), np.empty((n_obs, 2)), np.empty((n_obs, 3))
    by_pair = np.argsort(pair, kind="stable")
    cuts = np.flatnonzero(np.r_[True, pair[by_pair][1:] != pair[by_pair][:-1], True])
    for s0, s1 in zip(cuts[:-1], cuts[1:]):
        rows = by_pair[s0:s1]
        p = int(pair[rows[0]])
        sp, f, T = cache[p], feat[rows], initial.world_T_x[p]
        uvl[rows], uvr[rows] = sp.uv_rect_left_px[f], sp.uv_rect_right_px[f]
        pts_w[rows] = sp.points_cam_m[f] @ T[:3, :3].T + T[:3, 3]
    lengths = (tracks.ends - tracks.starts).astype(float)
    mean_w = np.stack([np.bincount(track, pts_w[:, c], len(tracks)) for c in range(3)], axis=1) / lengths[:, None]
    return track, pair, uvl, uvr, mean_w


def _stereo_model(rect: Rectification, cam_on_pose: np.ndarray, cfg: BundleConfig):
    """(calibration, noise, body_P_sensor) of the stereo factors."""
    import gtsam

    K = gtsam.Cal3_S2Stereo(rect.f_px, rect.f_px, 0.0, rect.cx_px, rect.cy_px, rect.baseline_m)
    cam_T_rect = np.eye(4)
    cam_T_rect[:3, :3] = rect.R1.T
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_k),
                                           gtsam.noiseModel.Isotropic.Sigma(3, cfg.sigma_px))
    return K, noise, gtsam.Pose3(cam_on_pose @ cam_T_rect)


def _lm(graph, values, cfg: BundleConfig):
    import gtsam

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_error_tol)
    params.setlambdaInitial(max(params.getlambdaInitial(), cfg.lambda_min))
    params.setlambdaLowerBound(cfg.lambda_min)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params)


def bundle_adjust(initial: Trajectory, pairs: Callable[[int], StereoPoints], links: Sequence[Link],
                  rect: Rectification, cfg: BundleConfig = BundleConfig(),
                  nav: NavFactors | None = None) -> BundleResult:
    """Refine world_T_cam poses by stereo bundle adjustment (in windows when the dive has more than
    cfg.window_pairs pairs: `bundle_adjust_windows`).

    Args:
        initial: world_T_cam at the pair times (the pose-graph SLAM) with covariances.
        pairs: pair index -> its StereoPoints (with uv_rect_left_px / uv_rect_right_px).
        rect: the rectification at feature scale that produced those coordinates.
        nav: the navigation graph's factors, kept as they are (the cameras then hang from its body poses, and
            its other variables are re-estimated too); when None, a prior per pose from `initial` and its
            covariance (standard deviations x cfg.nav_prior_scale).

    With cfg.estimate_sigma the stereo noise is read from the data first (`estimate_sigma_px`: a pilot solve of
    cfg.sigma_pilot_pairs pairs) and cfg.sigma_px is only where that pilot starts.
    """
    from dataclasses import replace

    pilot: dict = {}
    if cfg.estimate_sigma:
        pilot = estimate_sigma_px(initial, pairs, links, rect, cfg)
        if pilot.get("sigma_px"):
            cfg = replace(cfg, sigma_px=pilot["sigma_px"])
    if cfg.window_pairs > 0 and len(initial) > cfg.window_pairs:
        res = bundle_adjust_windows(initial, pairs, links, rect, cfg, nav)
    else:
        res = _bundle_whole(initial, pairs, links, rect, cfg, nav)
    res.sigma_px, res.sigma_pilot = cfg.sigma_px, pilot
    return res


MIN_PILOT_OBSERVATIONS = 2000
"""Fewest observations a pilot solve must have for its residuals to set the noise (else cfg.sigma_px stays)."""


def estimate_sigma_px(initial: Trajectory, pairs: Callable[[int], StereoPoints], links: Sequence[Link],
                      rect: Rectification, cfg: BundleConfig) -> dict:
    """The stereo measurement noise of this dive, from the residuals of a pilot bundle adjustment.

    The pilot is the whole bundle (cfg.sigma_px, Huber) over the cfg.sigma_pilot_pairs consecutive pairs in the
    middle of the dive, held only by weak priors from `initial` (the navigation left out, so that its weight
    cannot bend the residuals). The noise is the a-posteriori standard deviation of unit weight of geodesy
    (Helmert's variance-component estimate; Foerstner 1979): the root of the residuals' sum of squares (over
    u_left, u_right, v) over the degrees of freedom (observations less 3 per landmark and 6 per pose), gross errors
    (`GROSS_SIGMAS`) left out. Why: the noise follows the images (their resolution, blur, the detector) and
    weighs the stereo against the navigation's factors; the fixed 0.7 px was six times the residuals of 340x256
    images and made the bundle worse than its start (docs/performance.md).

    Returns {"sigma_px", "pairs", "observations", "landmarks", "time_s"}; "sigma_px" is None (with "reason") when
    the pilot has too few observations."""
    from dataclasses import replace

    t0 = time.perf_counter()
    n = len(initial)
    p = min(n, max(2, cfg.sigma_pilot_pairs))
    s = (n - p) // 2
    e = s + p
    sub = Trajectory(initial.stamp_s[s:e], initial.world_T_x[s:e],
                     None if initial.covariance is None else initial.covariance[s:e],
                     None if initial.ids is None else initial.ids[s:e], dict(initial.meta))
    sub_links = [Link(ln.i - s, ln.j - s, ln.idx_i, ln.idx_j) for ln in links if s <= ln.i < e and s <= ln.j < e]
    pilot_cfg = replace(cfg, window_pairs=0, estimate_sigma=False)
    out = {"pairs": [int(s), int(e)], "start_sigma_px": cfg.sigma_px}
    res = _bundle_whole(sub, lambda k: pairs(k + s), sub_links, rect, pilot_cfg, None)
    out.update(observations=res.n_observations, landmarks=res.n_tracks, time_s=time.perf_counter() - t0)
    if res.n_observations < MIN_PILOT_OBSERVATIONS or not np.isfinite(res.residual_sigma_px):
        out.update(sigma_px=None, reason=f"{res.n_observations} observations in the pilot's {p} pairs, fewer than "
                                         f"{MIN_PILOT_OBSERVATIONS}: stereo.bundle.sigma_px kept")
        return out
    out["sigma_px"] = float(np.clip(res.residual_sigma_px, SIGMA_PX_RANGE[0], SIGMA_PX_RANGE[1]))
    logger.info("bundle adjustment: stereo noise %.3f px from a pilot of pairs %d-%d (%d observations; "
                "stereo.bundle.sigma_px %.3g)", out["sigma_px"], s, e - 1, res.n_observations, cfg.sigma_px)
    return out


GROSS_SIGMAS = 10.0
"""Residuals beyond this many robust sigmas (1.4826 x their median absolute value) are gross errors, left out of
the noise estimate."""
SIGMA_PX_RANGE = (0.03, 5.0)
"""Bounds of an estimated noise (a pilot of perfect synthetic matches would otherwise weigh them without limit)."""


def _residual_sigma_px(track: np.ndarray, pair: np.ndarray, uvl: np.ndarray, uvr: np.ndarray, v: np.ndarray,
                       world_T_cam: np.ndarray, landmarks: np.ndarray, rect: Rectification) -> float:
    """The a-posteriori noise (px) of the stereo residuals at a solution: sqrt(sum r^2 / (n - u)), u the parameters
    fitted (3 per landmark, 6 per pose), gross errors left out."""
    cam_T_rect = np.eye(4)
    cam_T_rect[:3, :3] = rect.R1.T
    world_T_rect = world_T_cam @ cam_T_rect
    R, t = world_T_rect[pair, :3, :3], world_T_rect[pair, :3, 3]
    q = np.einsum("nji,nj->ni", R, landmarks[track] - t)  # rect_R_world (L - t)
    z = q[:, 2]
    ok = z > 1e-6
    if ok.sum() < 10:
        return float("nan")
    q, z = q[ok], z[ok]
    f, cx, cy, b = rect.f_px, rect.cx_px, rect.cy_px, rect.baseline_m
    r = np.concatenate([f * q[:, 0] / z + cx - uvl[ok, 0], f * (q[:, 0] - b) / z + cx - uvr[ok, 0],
                        f * q[:, 1] / z + cy - v[ok]])
    n_par = 3 * len(np.unique(track[ok])) + 6 * len(np.unique(pair[ok]))
    # gross errors (beyond GROSS_SIGMAS robust sigmas) left out; the rest kept as they are: the residuals have
    # heavy tails, and their median-based scale alone (half the RMS on synthetic 340x256 pairs) over-weights them
    keep = np.abs(r) <= GROSS_SIGMAS * 1.4826 * np.median(np.abs(r))
    dof = int(keep.sum()) - n_par
    if dof <= 0:
        return float("nan")
    return float(np.sqrt(np.sum(r[keep] ** 2) / dof))


def _bundle_whole(initial: Trajectory, pairs: Callable[[int], StereoPoints], links: Sequence[Link],
                  rect: Rectification, cfg: BundleConfig, nav: NavFactors | None) -> BundleResult:
    """`bundle_adjust` in one solve."""
    import gtsam

    X = gtsam.symbol_shorthand.X
    Lk = gtsam.symbol_shorthand.L
    t0 = time.perf_counter()
    tracks = track_arrays(links, cfg.min_track_length, cfg.max_landmarks)
    track, pair, uvl, uvr, mean_w = _observations(initial, pairs, tracks)
    n, n_obs = len(initial), len(track)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    if nav is not None:
        graph.push_back(nav.graph)
        values.insert(nav.values)
        pose_key = nav.pose_key
        cam_on_pose = np.asarray(nav.body_T_cam, float)
        for k in range(n):  # the cameras start where the SLAM put them
            values.update(pose_key(k), gtsam.Pose3(initial.world_T_x[k] @ np.linalg.inv(cam_on_pose)))
    else:
        pose_key = X
        cam_on_pose = np.eye(4)
        for k in range(n):
            values.insert(X(k), gtsam.Pose3(initial.world_T_x[k]))
            cov = None if initial.covariance is None else initial.covariance[k]
            graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(initial.world_T_x[k]),
                                             _prior_noise(cov, cfg.nav_prior_scale)))
    K, noise, body_P_sensor = _stereo_model(rect, cam_on_pose, cfg)
    t1 = time.perf_counter()
    # the one loop over observations, on Python numbers (the factors cannot be made in bulk)
    pose_keys = [pose_key(k) for k in range(n)]
    land_keys = [Lk(m) for m in range(len(tracks))]
    v_mid = 0.5 * (uvl[:, 1] + uvr[:, 1])
    add, Factor, Point = graph.add, gtsam.GenericStereoFactor3D, gtsam.StereoPoint2
    for m, p, ul, ur, v in zip(track.tolist(), pair.tolist(), uvl[:, 0].tolist(), uvr[:, 0].tolist(),
                               v_mid.tolist()):
        add(Factor(Point(ul, ur, v), noise, pose_keys[p], land_keys[m], K, body_P_sensor))
    for m in range(len(tracks)):
        values.insert(land_keys[m], mean_w[m])
    t2 = time.perf_counter()
    opt = _lm(graph, values, cfg)
    e0 = graph.error(values)
    result = opt.optimize()
    e1 = graph.error(result)
    out = np.array([result.atPose3(pose_key(k)).matrix() @ cam_on_pose for k in range(n)])
    logger.info("bundle adjustment: %d poses, %d tracks, %d observations, error %.4g -> %.4g in %d iterations",
                n, len(tracks), n_obs, e0, e1, opt.iterations())
    traj = Trajectory(initial.stamp_s, out, initial.covariance, initial.ids, dict(initial.meta))
    t3 = time.perf_counter()
    lm = np.array([result.atPoint3(k) for k in land_keys]).reshape(-1, 3)
    sigma = _residual_sigma_px(track, pair, uvl, uvr, v_mid, out, lm, rect) if n_obs else float("nan")
    return BundleResult(traj, len(tracks), n_obs, float(e0), float(e1), int(opt.iterations()),
                        {"tracks": t1 - t0, "graph": t2 - t1, "optimise": t3 - t2}, residual_sigma_px=sigma,
                        sigma_px=cfg.sigma_px)


def windows(n: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[start, end) of overlapping windows of `window` consecutive pairs covering 0..n-1, consecutive ones sharing
    at least `overlap` pairs (the last one starts early rather than be short)."""
    if window <= 0 or n <= window:
        return [(0, n)]
    if not 0 <= overlap < window:
        raise ValueError(f"stereo.bundle.overlap_pairs must be in 0..window_pairs-1 ({window - 1}), got {overlap}")
    out, s = [], 0
    while True:
        e = min(n, s + window)
        out.append((s, e))
        if e == n:
            return out
        s = min(e - overlap, n - window)


def bundle_adjust_windows(initial: Trajectory, pairs: Callable[[int], StereoPoints], links: Sequence[Link],
                          rect: Rectification, cfg: BundleConfig = BundleConfig(), nav: NavFactors | None = None,
                          separators: bool = True) -> BundleResult:
    """`bundle_adjust` in overlapping windows of cfg.window_pairs pairs (cfg.overlap_pairs shared), in time order,
    each with what it shares with the solved past held and the future's poses under the SLAM start's priors (the
    module's docstring says how, and whence the method).

    The navigation's variables are told apart by their gtsam.Symbol: 'x' keys are the graph's nodes in time order
    (a window owns those from its first pair's node up to the node before the pair that follows its last), any
    other key (the heading-bias nodes) is free in a window whose factors touch it. All of them must be Pose3.
    separators=False drops every factor and view that reaches outside the window instead (a control: the windows
    are then joined by nothing but their own navigation).
    With the navigation's factors, a later pose's prior is on the body pose, from the camera's start and the
    camera's covariance (the rig's lever arm left out of a prior that nav_prior_scale makes 10 times wider).

    The result's errors and iterations are sums over the windows (overlaps counted in each), its `windows` the
    size of each solve.
    """
    import gtsam

    X = gtsam.symbol_shorthand.X
    Lk = gtsam.symbol_shorthand.L
    t0 = time.perf_counter()
    n = len(initial)
    spans = windows(n, cfg.window_pairs, cfg.overlap_pairs)
    # max_landmarks bounds one solve: over the dive, as many per pair as a whole window has. A cap on the dive
    # would thin every window as the dive grows (200,000 tracks over 5,651 pairs left 80,000 to a window).
    tracks = track_arrays(links, cfg.min_track_length, window_landmarks(cfg, n))
    track, pair, uvl, uvr, landmarks = _observations(initial, pairs, tracks)
    v_mid = 0.5 * (uvl[:, 1] + uvr[:, 1])
    obs_start = np.r_[0, np.cumsum(tracks.ends - tracks.starts)]  # observations come in track order
    # the navigation's factors and their keys; the current estimate of every navigation variable
    current = gtsam.Values()
    if nav is not None:
        nav_factors = [nav.graph.at(i) for i in range(nav.graph.size())]
        nav_factors = [f for f in nav_factors if f is not None]
        current.insert(nav.values)
        pose_key, cam_on_pose = nav.pose_key, np.asarray(nav.body_T_cam, float)
        for k in range(n):
            current.update(pose_key(k), gtsam.Pose3(initial.world_T_x[k] @ np.linalg.inv(cam_on_pose)))
    else:
        pose_key, cam_on_pose = X, np.eye(4)
        nav_factors = []
        for k in range(n):
            current.insert(X(k), gtsam.Pose3(initial.world_T_x[k]))
            cov = None if initial.covariance is None else initial.covariance[k]
            nav_factors.append(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(initial.world_T_x[k]),
                                                      _prior_noise(cov, cfg.nav_prior_scale)))
    big = np.iinfo(np.int64).max
    f_lo = np.full(len(nav_factors), big, np.int64)  # least and greatest node index of each factor's 'x' keys
    f_hi = np.full(len(nav_factors), -1, np.int64)
    f_other: list[list[int]] = []  # its other keys
    for i, f in enumerate(nav_factors):
        other = []
        for key in f.keys():
            sym = gtsam.Symbol(key)
            if sym.chr() == ord("x"):
                f_lo[i], f_hi[i] = min(f_lo[i], sym.index()), max(f_hi[i], sym.index())
            else:
                other.append(int(key))
        f_other.append(other)
    only_other = np.flatnonzero(f_hi < 0)
    node = np.array([gtsam.Symbol(pose_key(k)).index() for k in range(n)], np.int64)
    pose_keys = [pose_key(k) for k in range(n)]
    # each pose comes from the window where it lies deepest inside (a dive border counts as far away)
    depth = np.full(n, -1)
    home = np.zeros(n, int)
    for w, (s, e) in enumerate(spans):
        k = np.arange(s, e)
        d = np.minimum(k - s if s > 0 else n, e - 1 - k if e < n else n)
        better = d > depth[s:e]
        depth[s:e][better], home[s:e][better] = d[better], w
    K, noise, body_P_sensor = _stereo_model(rect, cam_on_pose, cfg)
    start_on_pose = initial.world_T_x @ np.linalg.inv(cam_on_pose)
    fixed_noise = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    out = np.zeros((n, 4, 4))
    stats, e0_sum, e1_sum, iters = [], 0.0, 0.0, 0
    t1 = time.perf_counter()
    t_graph = t_opt = 0.0
    solved_other: set[int] = set()
    for sweep, w, (s, e) in [(sw, w, se) for sw in range(max(1, cfg.window_sweeps)) for w, se in enumerate(spans)]:
        ta = time.perf_counter()
        lo = node[s] if s > 0 else -1
        hi = node[e] - 1 if e < n else big  # the nodes up to the next pair's are this window's
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        touch = np.flatnonzero((f_hi >= lo) & (f_lo <= hi))
        free_other = {key for i in touch for key in f_other[i]}  # the bias nodes this window's nodes hang on

        def usable(key: int) -> bool:
            """Free here, or solved already: the nodes before the window, bias nodes of earlier windows. A
            navigation factor that reaches the unsolved future is left to the window that solves it (held at the
            start, its variables would pull this window's towards the SLAM's errors); after the first sweep all is
            solved."""
            sym = gtsam.Symbol(key)
            if sym.chr() == ord("x"):
                return lo <= sym.index() <= hi or (separators and (sym.index() < lo or sweep > 0))
            return key in free_other or (separators and (key in solved_other or sweep > 0))

        candidates = list(touch) + [i for i in only_other if any(key in free_other for key in f_other[i])]
        held: set[int] = set()
        free: set[int] = set()
        for i in sorted(candidates):
            keys = [int(key) for key in nav_factors[i].keys()]
            if not all(usable(key) for key in keys):
                continue
            graph.add(nav_factors[i])
            for key in keys:
                sym = gtsam.Symbol(key)
                (free if key in free_other or (sym.chr() == ord("x") and lo <= sym.index() <= hi) else held).add(key)
        # the landmarks this window's pairs see, with all their views: in the window, held in the solved past, and
        # in the unsolved future free under the SLAM start's prior (on the first sweep; held after)
        tw = np.unique(track[(pair >= s) & (pair < e)])
        lengths = obs_start[tw + 1] - obs_start[tw]
        rows = np.repeat(obs_start[tw] - np.r_[0, np.cumsum(lengths)[:-1]], lengths) + np.arange(lengths.sum())
        if not separators:
            rows = rows[(pair[rows] >= s) & (pair[rows] < e)]
        rows = rows[np.bincount(track[rows], minlength=len(tracks))[track[rows]] >= 2]
        tw = np.unique(track[rows])
        for p in np.unique(pair[rows]).tolist():
            if sweep == 0 and p >= e:  # the future: free, its navigation stands in by the start's prior
                free.add(int(pose_keys[p]))
                cov = None if initial.covariance is None else initial.covariance[p]
                graph.add(gtsam.PriorFactorPose3(pose_keys[p], gtsam.Pose3(start_on_pose[p]),
                                                 _prior_noise(cov, cfg.nav_prior_scale)))
            else:
                (free if s <= p < e else held).add(int(pose_keys[p]))
        held -= free
        for key in free:
            values.insert(key, current.atPose3(key))
        for key in held:
            values.insert(key, current.atPose3(key))
            graph.add(gtsam.PriorFactorPose3(key, current.atPose3(key), fixed_noise))
        add, Factor, Point = graph.add, gtsam.GenericStereoFactor3D, gtsam.StereoPoint2
        for m, p, ul, ur, v in zip(track[rows].tolist(), pair[rows].tolist(), uvl[rows, 0].tolist(),
                                   uvr[rows, 0].tolist(), v_mid[rows].tolist()):
            add(Factor(Point(ul, ur, v), noise, pose_keys[p], Lk(m), K, body_P_sensor))
        for m in tw.tolist():
            values.insert(Lk(m), landmarks[m])
        tb = time.perf_counter()
        opt = _lm(graph, values, cfg)
        e0 = graph.error(values)
        result = opt.optimize()
        e1 = graph.error(result)
        for key in free:
            current.update(key, result.atPose3(key))
        solved_other |= free_other
        for m in tw.tolist():
            landmarks[m] = result.atPoint3(Lk(m))
        for k in np.flatnonzero(home[s:e] == w) + s:
            out[k] = result.atPose3(pose_keys[k]).matrix() @ cam_on_pose
        tc = time.perf_counter()
        t_graph, t_opt = t_graph + tb - ta, t_opt + tc - tb
        e0_sum, e1_sum, iters = e0_sum + e0, e1_sum + e1, iters + opt.iterations()
        kinds = [gtsam.Symbol(k) for k in free]
        own = sum(k.chr() == ord("x") and lo <= k.index() <= hi for k in kinds)
        future = sum(k.chr() == ord("x") for k in kinds) - own
        stats.append({"sweep": sweep, "pairs": [int(s), int(e)], "free_poses": own, "future_poses": future,
                      "free_other": len(free) - own - future, "held": len(held), "landmarks": len(tw),
                      "factors": int(graph.size()), "iterations": int(opt.iterations()), "time_s": tc - ta})
        logger.info("bundle adjustment sweep %d, window %d/%d (pairs %d-%d): %d free, %d held, %d landmarks, "
                    "error %.4g -> %.4g in %d iterations", sweep + 1, w + 1, len(spans), s, e - 1, len(free),
                    len(held), len(tw), e0, e1, opt.iterations())
    traj = Trajectory(initial.stamp_s, out, initial.covariance, initial.ids, dict(initial.meta))
    return BundleResult(traj, len(tracks), len(track), float(e0_sum), float(e1_sum), int(iters),
                        {"tracks": t1 - t0, "graph": t_graph, "optimise": t_opt}, stats)
