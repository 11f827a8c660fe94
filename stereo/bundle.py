"""Stereo bundle adjustment in GTSAM over SIFT feature tracks, initialised by the SLAM and kept georeferenced.

* Tracks: the inlier correspondences of every verified relative pose (loop closures and neighbouring pairs) are
  joined by union-find into tracks of (pair, feature) observations; a track seen twice in one pair is split off.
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

from navigation.trajectory import Trajectory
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


def build_tracks(links: Sequence[Link], min_length: int = 2, max_tracks: int | None = None
                 ) -> list[list[tuple[int, int]]]:
    """Connected components of (pair, feature) observations over the links (scipy.sparse.csgraph), each track its
    observations sorted; tracks with a pair twice are dropped.

    max_tracks: keep at most this many, longest first; ties in a seeded random order, so that the cut thins the
    tracks of its length evenly over the dive instead of keeping those of the first pairs (which left the last
    ones of a survey with few)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    links = [ln for ln in links if len(ln.idx_i)]
    if not links:
        return []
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
    pairs_l, feats_l = pair.tolist(), feat.tolist()
    return [list(zip(pairs_l[s:e], feats_l[s:e])) for s, e in zip(starts.tolist(), ends.tolist())]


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
    tracks = build_tracks(links, cfg.min_track_length, cfg.max_landmarks)
    n = len(initial)
    used_pairs = sorted({p for t in tracks for p, _ in t})
    cache: dict[int, StereoPoints] = {p: pairs(p) for p in used_pairs}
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
    n_obs = 0
    for m, track in enumerate(tracks):
        pts_w = []
        for p, f in track:
            sp = cache[p]
            uvl, uvr = sp.uv_rect_left_px[f], sp.uv_rect_right_px[f]
            graph.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(uvl[0], uvr[0], 0.5 * (uvl[1] + uvr[1])),
                                                  noise, pose_key(p), Lk(m), K, body_P_sensor))
            T = initial.world_T_x[p]
            pts_w.append(T[:3, :3] @ sp.points_cam_m[f] + T[:3, 3])
            n_obs += 1
        values.insert(Lk(m), np.mean(pts_w, axis=0))
    t2 = time.perf_counter()
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_error_tol)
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
