"""Stereo bundle adjustment in GTSAM over SIFT feature tracks, initialised by the SLAM and kept georeferenced.

* Tracks: the inlier correspondences of every verified relative pose (loop closures and neighbouring pairs) are
  joined into tracks of (pair, feature) observations (connected components, scipy.sparse.csgraph); a track seen
  twice in one pair is dropped.
* Factors: one GenericStereoFactor3D per observation, StereoPoint2(u_left, u_right, v) in RECTIFIED coordinates at
  feature scale, Cal3_S2Stereo of the rectified rig, and body_P_sensor = cam_T_rect, so that the pose variables stay
  world_T_cam of the original left camera. Huber-robust.
* Navigation: the navigation keeps the solution metric-georeferenced: a prior on every pose from the SLAM
  trajectory and its marginal covariance (times `nav_prior_scale`), or the caller's own navigation factors.
* Memory: at most `max_landmarks` tracks (the longest), so the problem size is bounded whatever the dive length.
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


def bundle_adjust(initial: Trajectory, pairs: Callable[[int], StereoPoints], links: Sequence[Link],
                  rect: Rectification, cfg: BundleConfig = BundleConfig(),
                  nav: NavFactors | None = None) -> BundleResult:
    """Refine world_T_cam poses by stereo bundle adjustment.

    Args:
        initial: world_T_cam at the pair times (the pose-graph SLAM) with covariances.
        pairs: pair index -> its StereoPoints (with uv_rect_left_px / uv_rect_right_px).
        rect: the rectification at feature scale that produced those coordinates.
        nav: the navigation graph's factors, kept as they are (the cameras then hang from its body poses, and
            its other variables are re-estimated too); when None, a prior per pose from `initial` and its
            covariance (standard deviations x cfg.nav_prior_scale).
    """
    import gtsam

    X = gtsam.symbol_shorthand.X
    Lk = gtsam.symbol_shorthand.L
    t0 = time.perf_counter()
    tracks = track_arrays(links, cfg.min_track_length, cfg.max_landmarks)
    track, pair, feat = tracks.observations()
    n = len(initial)
    cache: dict[int, StereoPoints] = {p: pairs(p) for p in np.unique(pair).tolist()}
    # every observation's measurement and world point, gathered pair by pair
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
    # each landmark starts at the mean of its observations' points
    lengths = (tracks.ends - tracks.starts).astype(float)
    mean_w = np.stack([np.bincount(track, pts_w[:, c], len(tracks)) for c in range(3)], axis=1) / lengths[:, None]
    K = gtsam.Cal3_S2Stereo(rect.f_px, rect.f_px, 0.0, rect.cx_px, rect.cy_px, rect.baseline_m)
    cam_T_rect = np.eye(4)
    cam_T_rect[:3, :3] = rect.R1.T
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_k),
                                           gtsam.noiseModel.Isotropic.Sigma(3, cfg.sigma_px))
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
    body_P_sensor = gtsam.Pose3(cam_on_pose @ cam_T_rect)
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
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_error_tol)
    params.setlambdaInitial(max(params.getlambdaInitial(), cfg.lambda_min))
    params.setlambdaLowerBound(cfg.lambda_min)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    e0 = graph.error(values)
    result = opt.optimize()
    e1 = graph.error(result)
    out = np.array([result.atPose3(pose_key(k)).matrix() @ cam_on_pose for k in range(n)])
    logger.info("bundle adjustment: %d poses, %d tracks, %d observations, error %.4g -> %.4g in %d iterations",
                n, len(tracks), n_obs, e0, e1, opt.iterations())
    traj = Trajectory(initial.stamp_s, out, initial.covariance, initial.ids, dict(initial.meta))
    t3 = time.perf_counter()
    return BundleResult(traj, len(tracks), n_obs, float(e0), float(e1), int(opt.iterations()),
                        {"tracks": t1 - t0, "graph": t2 - t1, "optimise": t3 - t2})
