"""Visual loop closures, as Mahon et al. 2008: propose from the navigation, verify with stereo, optimise, repeat.

* propose(): pose pairs that are not neighbours in time and whose image footprints (where each camera's optical axis
  meets the seafloor, +- the footprint half-size) can overlap given the trajectory and its uncertainty. A scipy
  cKDTree over the footprint centres finds the nearby pairs (never all pairs); a Mahalanobis gate on the separation
  beyond the overlap distance keeps the plausible ones. Its variance is the two footprints' relative uncertainty,
  from the joint posterior's samples (Trajectory.samples) when the solver gives them, else the two marginals added.
* close_loops(): propose -> verify (stereo.relative_pose, with the navigation's prediction as a gate) -> add the
  accepted constraints -> re-solve the navigation graph -> repeat until no new closure is accepted.
The solver is any callable `solve(constraints) -> Trajectory` (world_T_cam with covariances), normally the
navigation graph; tests use a small GTSAM pose graph.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.frames import adjoint
from core.measurements import RelativePoseConstraint
from core.trajectory import Trajectory
from stereo.config import LoopConfig, RelativePoseConfig
from stereo.relative_pose import RelativePoseResult

logger = logging.getLogger(__name__)


@dataclass
class LoopCandidate:
    i: int
    j: int
    separation_m: float  # horizontal distance of the footprint centres
    mahalanobis: float  # of the separation beyond the overlap distance


@dataclass
class Hypothesis:
    """A candidate to verify: the pair indices and the navigation's prediction of cam_i_T_cam_j."""

    i: int
    j: int
    prior_T: np.ndarray
    prior_cov: np.ndarray


def relative_prior(traj: Trajectory, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Predicted cam_i_T_cam_j and its covariance (camera j frame) from the marginals, ignoring their correlation
    (conservative: the correlated drift of a dead-reckoned chain only makes the true relative uncertainty smaller)."""
    Ti, Tj = traj.world_T_x[i], traj.world_T_x[j]
    T_ij = np.linalg.inv(Ti) @ Tj
    if traj.covariance is None:
        return T_ij, np.diag([1e-2] * 3 + [1.0] * 3)
    A = adjoint(np.linalg.inv(T_ij))
    return T_ij, A @ traj.covariance[i] @ A.T + traj.covariance[j]


def footprint_centres(world_T_cam: np.ndarray, altitude_m: np.ndarray) -> np.ndarray:
    """(N, 3) where each optical axis meets the seafloor, `altitude_m` (N,) along the axis."""
    return world_T_cam[:, :3, 3] + world_T_cam[:, :3, 2] * np.asarray(altitude_m, float)[:, None]


def _footprint_errors(world_T_cam: np.ndarray, samples: np.ndarray, altitude_m: np.ndarray) -> np.ndarray:
    """(N, K, 2) world north/east error of each footprint centre under each posterior sample (N, K, 6): a camera
    error [dtheta, dt] in its own frame moves the centre by R (dt + altitude * dtheta x z)."""
    s = np.asarray(samples, float)
    local = s[..., 3:].copy()
    local[..., 0] += altitude_m[:, None] * s[..., 1]  # dtheta x (0, 0, 1) = (dtheta_y, -dtheta_x, 0)
    local[..., 1] -= altitude_m[:, None] * s[..., 0]
    return np.einsum("nij,nkj->nki", world_T_cam[:, :2, :3], local)


def propose(traj: Trajectory, altitude_m: np.ndarray, half_size_m: np.ndarray, cfg: LoopConfig = LoopConfig(),
            exclude: set[tuple[int, int]] | None = None) -> list[LoopCandidate]:
    """Loop-closure candidates (i < j) from a trajectory of world_T_cam poses.

    Args:
        altitude_m: (N,) camera-to-seafloor distance along the optical axis (NaN: pose skipped).
        half_size_m: (N,) half of the smaller footprint side at that altitude.
        exclude: pairs already verified (any verdict), not proposed again.
    """
    from scipy.spatial import cKDTree

    n = len(traj)
    alt = np.asarray(altitude_m, float)
    half = np.asarray(half_size_m, float)
    ok = np.isfinite(alt) & np.isfinite(half)
    idx = np.nonzero(ok)[0]
    if len(idx) < 2:
        return []
    c = footprint_centres(traj.world_T_x[idx], alt[idx])[:, :2]
    if traj.covariance is not None:
        R = traj.world_T_x[idx, :3, :3]
        P = R @ traj.covariance[idx][:, 3:, 3:] @ np.swapaxes(R, 1, 2)  # world-frame position covariance
        # the footprint centre also moves with the attitude error (rotation x altitude), to first order
        Pr = R @ traj.covariance[idx][:, :3, :3] @ np.swapaxes(R, 1, 2)
        P = P + Pr * (alt[idx] ** 2)[:, None, None]
        P = P[:, :2, :2]
    else:
        P = np.zeros((len(idx), 2, 2))
    sig_max = np.sqrt(np.maximum(np.linalg.eigvalsh(P)[:, -1], 0))
    d_overlap = 2 * (1 - cfg.footprint_overlap) * half[idx]
    radius = d_overlap + cfg.gate_sigma * (sig_max + sig_max.max())
    # Every pair within the largest reach at once, as arrays: a loop in Python over the pairs in reach (about 90 a
    # pose at a survey's line spacing) grew to minutes at a whole dive's 26,000 poses
    pairs = cKDTree(c).query_pairs(float(radius.max() + d_overlap.max()), output_type="ndarray")
    if len(pairs) == 0:
        return []
    pa, pb = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)  # a < b, so i = idx[a] < j = idx[b]
    dvec = c[pb] - c[pa]
    d = np.linalg.norm(dvec, axis=1)
    keep = (d <= radius[pa] + d_overlap.max()) & (idx[pb] - idx[pa] >= cfg.min_index_gap)
    if exclude:
        done = np.fromiter((i * n + j for i, j in exclude), np.int64, len(exclude))
        keep &= ~np.isin(idx[pa] * n + idx[pb], done)
    pa, pb, dvec, d = pa[keep], pb[keep], dvec[keep], d[keep]
    if not len(pa):
        return []
    excess = np.maximum(0.0, d - 0.5 * (d_overlap[pa] + d_overlap[pb]))
    u = dvec / np.maximum(d, 1e-12)[:, None]
    if traj.samples is not None and traj.covariance is not None:
        # The relative uncertainty of the two footprints from the joint posterior's samples: once loops have closed,
        # two poses far apart in time are known relative to each other far better than either is in the world.
        # In blocks of pairs: the (pairs, samples, 2) differences of a whole dive at once would take gigabytes.
        dc = _footprint_errors(traj.world_T_x[idx], traj.samples[idx], alt[idx])  # (M, K, 2)
        s2 = np.empty(len(pa))
        for k0 in range(0, len(pa), _PAIRS_PER_BLOCK):
            k = slice(k0, k0 + _PAIRS_PER_BLOCK)
            s2[k] = np.mean(np.einsum("pkd,pd->pk", dc[pb[k]] - dc[pa[k]], u[k]) ** 2, axis=1)
    else:
        s2 = np.einsum("pd,pde,pe->p", u, P[pa] + P[pb], u)  # the two marginals, ignoring their correlation
    with np.errstate(divide="ignore", invalid="ignore"):
        m = np.where(excess > 0, excess / np.sqrt(s2), 0.0)
    m[(excess > 0) & ~(s2 > 0)] = np.inf
    ok = np.flatnonzero(m <= cfg.gate_sigma)
    # per first pose, its best max_candidates_per_pair by (Mahalanobis distance, separation), first poses in order
    order = ok[np.lexsort((pb[ok], d[ok], m[ok], pa[ok]))]
    first = pa[order]
    start = np.r_[0, np.flatnonzero(np.diff(first)) + 1]
    rank = np.arange(len(order)) - np.repeat(start, np.diff(np.r_[start, len(order)]))
    sel = order[rank < cfg.max_candidates_per_pair]
    return [LoopCandidate(int(idx[pa[k]]), int(idx[pb[k]]), float(d[k]), float(m[k])) for k in sel]


_PAIRS_PER_BLOCK = 50_000


@dataclass
class LoopResult:
    trajectory: Trajectory  # after the last optimisation
    constraints: list[RelativePoseConstraint]  # accepted
    hypotheses: list[RelativePoseResult] = field(default_factory=list)  # every verified hypothesis, any verdict
    iterations: list[dict] = field(default_factory=list)  # per round: proposed, accepted


def close_loops(initial: Trajectory, altitude_m: np.ndarray, half_size_m: np.ndarray,
                verify: Callable[[list[Hypothesis]], list[RelativePoseResult]],
                solve: Callable[[list[RelativePoseConstraint]], Trajectory], cfg: LoopConfig = LoopConfig(),
                fixed: Sequence[RelativePoseConstraint] = ()) -> LoopResult:
    """Propose / verify / optimise until no new closure is accepted (or cfg.max_iterations rounds).

    Args:
        initial: world_T_cam at the pair times with covariances (the navigation-only SLAM).
        verify: verifies a batch of hypotheses (stereo.relative_pose per item, possibly on a cluster).
        solve: re-optimises the navigation graph with the given constraints.
        fixed: constraints always included (e.g. visual odometry).
    """
    traj = initial
    tried: set[tuple[int, int]] = set()
    accepted: list[RelativePoseConstraint] = []
    hyps: list[RelativePoseResult] = []
    rounds: list[dict] = []
    for it in range(cfg.max_iterations):
        cands = propose(traj, altitude_m, half_size_m, cfg, tried)
        batch = [Hypothesis(c.i, c.j, *relative_prior(traj, c.i, c.j)) for c in cands]
        tried.update((c.i, c.j) for c in cands)
        results = verify(batch) if batch else []
        hyps.extend(results)
        new = [RelativePoseConstraint(r.i, r.j, r.cam_i_T_cam_j, r.covariance, "visual", r.n_inliers)
               for r in results if r.accepted]
        rounds.append({"iteration": it, "proposed": len(batch), "accepted": len(new)})
        logger.info("loop closures, round %d: %d proposed, %d accepted", it, len(batch), len(new))
        if not new:
            break
        accepted.extend(new)
        traj = solve(list(fixed) + accepted)
    return LoopResult(traj, accepted, hyps, rounds)


def verify_hypothesis(h: Hypothesis, sp_i, sp_j, cfg: RelativePoseConfig, prior_gate_sigma: float
                      ) -> RelativePoseResult:
    """One hypothesis with stereo.relative_pose, gated by the navigation's prediction."""
    from stereo.relative_pose import relative_pose

    return relative_pose(sp_i, sp_j, cfg, h.i, h.j, h.prior_T, h.prior_cov, prior_gate_sigma)


def registration_errors(traj: Trajectory, results: Sequence[RelativePoseResult], points: Callable[[int], np.ndarray]
                        ) -> np.ndarray:
    """Per accepted closure, the median distance between its inlier features mapped into the world through each of
    the two poses (Williams 2010, fig. 9b): small when the trajectory agrees with the visual registration.

    Args:
        points: pair index -> (N, 3) points_cam_m of that pair.
    """
    errs = []
    for r in results:
        if not r.accepted or len(r.inliers_i) == 0:
            continue
        Pi = points(r.i)[r.inliers_i]
        Pj = points(r.j)[r.inliers_j]
        Ti, Tj = traj.world_T_x[r.i], traj.world_T_x[r.j]
        wi = Pi @ Ti[:3, :3].T + Ti[:3, 3]
        wj = Pj @ Tj[:3, :3].T + Tj[:3, 3]
        errs.append(float(np.median(np.linalg.norm(wi - wj, axis=1))))
    return np.asarray(errs)


def odometry_pose_graph(trajectory: Trajectory, step_sigmas: np.ndarray, prior_sigmas: np.ndarray | None = None):
    """A small GTSAM pose graph over a navigation trajectory: a prior on the first pose, between factors of its
    consecutive steps, and the loop-closure constraints given to solve(). It stands in for the navigation graph in
    tests and when the navigation package offers no solver; it is not georeferenced beyond the first pose.

    Args:
        step_sigmas: (6,) or (N-1, 6) standard deviations of each step (rotation rad, translation m).
    Returns:
        solve(constraints) -> Trajectory with marginal covariances.
    """
    import gtsam

    T = trajectory.world_T_x
    n = len(T)
    sig = np.broadcast_to(np.asarray(step_sigmas, float), (max(n - 1, 1), 6))

    def solve(constraints: Sequence[RelativePoseConstraint]) -> Trajectory:
        g = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        X = gtsam.symbol_shorthand.X
        ps = prior_sigmas if prior_sigmas is not None else np.array([1e-4] * 3 + [1e-3] * 3)
        g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(T[0]), gtsam.noiseModel.Diagonal.Sigmas(ps)))
        for k in range(n):
            v.insert(X(k), gtsam.Pose3(T[k]))
            if k:
                g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(np.linalg.inv(T[k - 1]) @ T[k]),
                                               gtsam.noiseModel.Diagonal.Sigmas(np.array(sig[k - 1]))))
        for c in constraints:
            g.add(gtsam.BetweenFactorPose3(X(c.i), X(c.j), gtsam.Pose3(c.cam_i_T_cam_j),
                                           gtsam.noiseModel.Gaussian.Covariance(np.asarray(c.covariance))))
        res = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
        marg = gtsam.Marginals(g, res)
        out = np.array([res.atPose3(X(k)).matrix() for k in range(n)])
        cov = np.array([marg.marginalCovariance(X(k)) for k in range(n)])
        return Trajectory(trajectory.stamp_s, out, cov, trajectory.ids, dict(trajectory.meta))

    return solve


def crossover_coverage(truth_world_T_cam: np.ndarray, altitude_m: np.ndarray, half_size_m: np.ndarray,
                       accepted_ij: Sequence[tuple[int, int]], min_index_gap: int, window: int = 3
                       ) -> tuple[float, int]:
    """Fraction of the true crossovers that an accepted closure covers, and their number.

    A true crossover is a pose pair at least `min_index_gap` apart whose TRUE footprint centres are within one
    footprint half-size (footprints overlapping by about half or more). It is covered when an accepted closure links
    poses within `window` of both of its ends.
    """
    from scipy.spatial import cKDTree

    c = footprint_centres(truth_world_T_cam, np.nan_to_num(np.asarray(altitude_m, float)))[:, :2]
    half = np.asarray(half_size_m, float)
    ok = np.isfinite(half) & np.isfinite(altitude_m)
    tree = cKDTree(c)
    true_pairs = [(i, j) for i, j in tree.query_pairs(float(np.nanmedian(half)))
                  if ok[i] and ok[j] and abs(j - i) >= min_index_gap]
    if not true_pairs:
        return float("nan"), 0
    acc = np.array([(min(a, b), max(a, b)) for a, b in accepted_ij]).reshape(-1, 2)
    covered = 0
    for i, j in true_pairs:
        i, j = min(i, j), max(i, j)
        if len(acc) and np.any((np.abs(acc[:, 0] - i) <= window) & (np.abs(acc[:, 1] - j) <= window)):
            covered += 1
    return covered / len(true_pairs), len(true_pairs)
