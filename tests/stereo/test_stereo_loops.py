"""Loop-closure proposals and the propose / verify / optimise loop on a synthetic stereo survey with known truth."""

from __future__ import annotations

import numpy as np
import pytest

from navigation.metrics import ate_m
from stereo.config import LoopConfig, RelativePoseConfig
from stereo.loops import close_loops, propose, registration_errors, relative_prior, verify_hypothesis
from stereo.relative_pose import pose_error
from stereo.synthetic import make_survey, pose_graph_solver


@pytest.fixture(scope="module")
def survey():
    return make_survey(seed=1, density_per_m2=500)


def _ate(traj, truth):
    return float(np.sqrt(np.mean(np.sum((traj.world_T_x[:, :3, 3] - truth.world_T_x[:, :3, 3]) ** 2, axis=1))))


def _true_rel(s, i, j):
    return np.linalg.inv(s.truth.world_T_x[i]) @ s.truth.world_T_x[j]


def test_propose_finds_crossovers_and_never_neighbours(survey):
    s = survey
    n = len(s.pairs)
    alt = np.full(n, s.altitude_m)
    half = np.full(n, s.half_size_m)
    cfg = LoopConfig()
    cands = propose(s.dead_reckoning, alt, half, cfg)
    assert cands and all(c.j - c.i >= cfg.min_index_gap for c in cands)
    assert len(cands) < n * cfg.max_candidates_per_pair
    # true crossovers: footprint centres within the overlap distance under the TRUE trajectory
    from stereo.loops import footprint_centres

    c = footprint_centres(s.truth.world_T_x, alt)[:, :2]
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    true = {(i, j) for i in range(n) for j in range(i + cfg.min_index_gap, n) if d[i, j] < s.half_size_m}
    got = {(k.i, k.j) for k in cands}
    firsts = {i for i, _ in true}
    covered = {i for i, _ in got}
    assert len(firsts & covered) / len(firsts) > 0.8
    # a tighter gate with a certain trajectory proposes fewer
    s2 = propose(s.truth, alt, half, cfg)
    assert len(s2) <= len(cands)


def test_propose_gates_on_the_relative_uncertainty_of_correlated_poses(survey):
    """A trajectory that is the truth shifted by one unknown world offset (0.5 m sigma): each pose is uncertain, but
    every pair's relative position is exact. With the joint posterior's samples only pairs whose footprints truly
    overlap are proposed; with the marginals alone, pairs up to a metre or more apart come too."""
    from core.trajectory import Trajectory
    from stereo.loops import footprint_centres

    s = survey
    n = len(s.pairs)
    alt = np.full(n, s.altitude_m)
    half = np.full(n, s.half_size_m)
    cfg = LoopConfig(max_candidates_per_pair=50)
    rng = np.random.default_rng(4)
    offset_world = rng.normal(0, 0.5, size=(64, 3))  # the same draws for every pose
    T = s.truth.world_T_x.copy()
    T[:, :3, 3] += offset_world[0]
    samples = np.zeros((n, 64, 6))
    samples[..., 3:] = np.einsum("nji,kj->nki", T[:, :3, :3], offset_world)  # world offset in each camera frame
    cov = np.tile(np.diag([1e-8] * 3 + [0.25] * 3), (n, 1, 1))
    joint = propose(Trajectory(s.truth.stamp_s, T, cov, samples=samples), alt, half, cfg)
    marginal = propose(Trajectory(s.truth.stamp_s, T, cov), alt, half, cfg)
    c = footprint_centres(s.truth.world_T_x, alt)[:, :2]
    need = 2 * (1 - cfg.footprint_overlap) * s.half_size_m
    sep = lambda cands: np.array([np.linalg.norm(c[k.j] - c[k.i]) for k in cands])  # noqa: E731
    assert joint and sep(joint).max() <= need + 1e-6
    assert sep(marginal).max() > need + 0.5
    assert {(k.i, k.j) for k in joint} <= {(k.i, k.j) for k in marginal}
    # every truly overlapping pair is among them
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    true = {(i, j) for i in range(n) for j in range(i + cfg.min_index_gap, n) if d[i, j] < need - 1e-6}
    assert true <= {(k.i, k.j) for k in joint}


@pytest.mark.parametrize("with_samples", [False, True])
def test_propose_equals_a_brute_force_gate_over_all_pairs(survey, with_samples):
    """propose's array form (every pair in reach at once, the samples in blocks, the best few per first pose) picks
    exactly what the gate picks when every pair is evaluated one by one, with pairs excluded, unequal uncertainties,
    poses without an altitude and blocks smaller than the pairs."""
    from core.trajectory import Trajectory
    from stereo import loops
    from stereo.loops import _footprint_errors, footprint_centres

    s = survey
    n = len(s.pairs)
    rng = np.random.default_rng(7)
    alt = np.full(n, s.altitude_m)
    alt[::23] = np.nan
    half = np.full(n, s.half_size_m) * rng.uniform(0.9, 1.1, n)
    cfg = LoopConfig(max_candidates_per_pair=2)
    sig = rng.uniform(0.02, 0.3, n)
    cov = np.zeros((n, 6, 6))
    cov[:, :3, :3] = np.eye(3) * 1e-6
    cov[:, 3:, 3:] = np.eye(3) * (sig ** 2)[:, None, None]
    samples = rng.standard_normal((n, 32, 6)) * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))[:, None]
    traj = Trajectory(s.dead_reckoning.stamp_s, s.dead_reckoning.world_T_x, cov,
                      samples=samples if with_samples else None)
    exclude = {(i, j) for i in range(0, n, 5) for j in range(i + cfg.min_index_gap, n, 7)}

    old_block = loops._PAIRS_PER_BLOCK
    loops._PAIRS_PER_BLOCK = 97
    try:
        got = [(k.i, k.j, k.separation_m, k.mahalanobis) for k in propose(traj, alt, half, cfg, exclude)]
    finally:
        loops._PAIRS_PER_BLOCK = old_block

    # the same gate, pair by pair
    ok = np.flatnonzero(np.isfinite(alt))
    c = footprint_centres(traj.world_T_x[ok], alt[ok])[:, :2]
    R = traj.world_T_x[ok, :3, :3]
    P = (R @ cov[ok][:, 3:, 3:] @ np.swapaxes(R, 1, 2) + R @ cov[ok][:, :3, :3] @ np.swapaxes(R, 1, 2)
         * (alt[ok] ** 2)[:, None, None])[:, :2, :2]
    sig_max = np.sqrt(np.linalg.eigvalsh(P)[:, -1])
    d_ov = 2 * (1 - cfg.footprint_overlap) * half[ok]
    reach = d_ov + cfg.gate_sigma * (sig_max + sig_max.max()) + d_ov.max()
    dc = _footprint_errors(traj.world_T_x[ok], samples[ok], alt[ok]) if with_samples else None
    best: dict[int, list] = {}
    for a in range(len(ok)):
        for b in range(a + 1, len(ok)):
            i, j = int(ok[a]), int(ok[b])
            v = c[b] - c[a]
            d = float(np.linalg.norm(v))
            if j - i < cfg.min_index_gap or (i, j) in exclude or d > reach[a]:
                continue
            u = v / max(d, 1e-12)
            s2 = float(np.mean(((dc[b] - dc[a]) @ u) ** 2)) if with_samples else float(u @ (P[a] + P[b]) @ u)
            excess = max(0.0, d - 0.5 * (d_ov[a] + d_ov[b]))
            m = excess / np.sqrt(s2) if excess > 0 else 0.0
            if m <= cfg.gate_sigma:
                best.setdefault(i, []).append((m, d, j))
    want = [(i, j, d, m) for i in sorted(best) for m, d, j in sorted(best[i])[:cfg.max_candidates_per_pair]]
    assert len(got) > 50
    assert [(i, j) for i, j, _, _ in got] == [(i, j) for i, j, _, _ in want]
    np.testing.assert_allclose([g[2:] for g in got], [w[2:] for w in want], rtol=1e-9, atol=1e-12)


def test_relative_prior_matches_truth_within_covariance(survey):
    s = survey
    T, C = relative_prior(s.dead_reckoning, 5, 60)
    e = np.linalg.inv(_true_rel(s, 5, 60)) @ T
    assert np.linalg.norm(e[:3, 3]) < 4 * np.sqrt(np.trace(C[3:, 3:]))


@pytest.fixture(scope="module")
def loop_run(survey):
    s = survey
    n = len(s.pairs)
    solve = pose_graph_solver(s.dead_reckoning, s.odometry_sigmas)
    init = solve([])
    alt = np.full(n, s.altitude_m)
    half = np.full(n, s.half_size_m)

    def verify(batch):
        return [verify_hypothesis(h, s.pairs[h.i], s.pairs[h.j], RelativePoseConfig(), 5.0) for h in batch]

    return close_loops(init, alt, half, verify, solve, LoopConfig())


def _ate_aligned(traj, truth):
    return ate_m(traj, truth, align=True)


def test_close_loops_bounds_drift_and_closures_are_correct(survey, loop_run):
    s, res = survey, loop_run
    n = len(s.pairs)
    assert len(res.constraints) > 50
    assert res.iterations[-1]["accepted"] == 0 or len(res.iterations) == LoopConfig().max_iterations
    errs = np.array([pose_error(c.cam_i_T_cam_j, _true_rel(s, c.i, c.j)) for c in res.constraints])
    correct = (errs[:, 0] < 0.05) & (errs[:, 1] < 1.0)
    assert correct.mean() >= 0.99, errs[~correct]
    from stereo.loops import crossover_coverage

    cover, n_true = crossover_coverage(s.truth.world_T_x, np.full(n, s.altitude_m), np.full(n, s.half_size_m),
                                       [(c.i, c.j) for c in res.constraints], LoopConfig().min_index_gap)
    assert n_true > 20 and cover >= 0.8, (cover, n_true)
    ate_dr, ate_slam = _ate(s.dead_reckoning, s.truth), _ate(res.trajectory, s.truth)
    assert ate_slam < ate_dr / 5, (ate_dr, ate_slam)
    assert all(h.reason for h in res.hypotheses)
    # registration error of the closures' features (Williams 2010 fig 9b): SLAM << dead reckoning
    pts = lambda k: s.pairs[k].points_cam_m  # noqa: E731
    reg_slam = registration_errors(res.trajectory, res.hypotheses, pts)
    reg_dr = registration_errors(s.dead_reckoning, res.hypotheses, pts)
    # the SLAM figure sits at the noise floor of the points themselves (depth sigma ~1.6 cm at 2 m)
    assert np.median(reg_slam) < 0.02 and np.median(reg_dr) > 1.5 * np.median(reg_slam)


@pytest.fixture(scope="module")
def ba_links(survey, loop_run):
    """Closure inliers plus the relative poses of each pair with its next two, as the bundle_adjust stage does."""
    from stereo.bundle import Link
    from stereo.relative_pose import relative_pose

    s, res = survey, loop_run
    n = len(s.pairs)
    links = [Link(h.i, h.j, h.inliers_i, h.inliers_j) for h in res.hypotheses if h.accepted]
    for k in range(n - 1):
        for d in (1, 2):
            if k + d < n:
                r = relative_pose(s.pairs[k], s.pairs[k + d], RelativePoseConfig(), k, k + d)
                if r.accepted:
                    links.append(Link(k, k + d, r.inliers_i, r.inliers_j))
    return links


def test_bundle_adjustment_refines_the_pose_graph(survey, loop_run, ba_links):
    from stereo.bundle import build_tracks, bundle_adjust
    from stereo.config import BundleConfig

    s, res, links = survey, loop_run, ba_links
    tracks = build_tracks(links)
    # tracks are consistent with the simulator's landmark ids
    pure = [len({int(s.landmark_ids[p][f]) for p, f in t}) == 1 for t in tracks[:2000]]
    assert np.mean(pure) > 0.99
    ba = bundle_adjust(res.trajectory, lambda k: s.pairs[k], links, s.rect, BundleConfig())
    before, after = _ate_aligned(res.trajectory, s.truth), _ate_aligned(ba.trajectory, s.truth)
    assert ba.final_error < ba.initial_error
    assert after < 0.6 * before and after < 0.004, (before, after)
    # still georeferenced: the unaligned error stays at the pose graph's level
    assert _ate(ba.trajectory, s.truth) < 1.5 * _ate(res.trajectory, s.truth)


def test_bundle_adjustment_keeps_navigation_factors(survey, loop_run, ba_links):
    """With the navigation's own factors (here odometry between body poses, camera on a lever arm) in the bundle."""
    import gtsam

    from core.frames import make_pose, rot_z
    from stereo.bundle import NavFactors, bundle_adjust
    from stereo.config import BundleConfig

    s, res = survey, loop_run
    n = len(s.pairs)
    body_T_cam = make_pose(rot_z(0.1), [0.4, 0.05, 0.3])
    cam_T_body = np.linalg.inv(body_T_cam)
    X = gtsam.symbol_shorthand.X
    dr_body = s.dead_reckoning.world_T_x @ cam_T_body
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(dr_body[0]),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4] * 3 + [1e-3] * 3))))
    for k in range(n):
        v.insert(X(k), gtsam.Pose3(dr_body[k]))
        if k:
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(np.linalg.inv(dr_body[k - 1]) @ dr_body[k]),
                                           gtsam.noiseModel.Diagonal.Sigmas(s.odometry_sigmas)))
    ba = bundle_adjust(res.trajectory, lambda k: s.pairs[k], ba_links, s.rect, BundleConfig(),
                       NavFactors(g, v, X, body_T_cam))
    before, after = _ate_aligned(res.trajectory, s.truth), _ate_aligned(ba.trajectory, s.truth)
    assert after < 0.6 * before and after < 0.005, (before, after)


def test_track_cap_keeps_the_longest_and_thins_the_rest_evenly_over_the_dive():
    from stereo.bundle import Link, build_tracks

    # 100 pairs, each linked to the next by 50 features (tracks of 2), plus 30 long tracks through pairs 0..4
    links = [Link(k, k + 1, np.arange(100, 150), np.arange(200, 250)) for k in range(99)]
    links += [Link(k, k + 1, np.arange(30), np.arange(30)) for k in range(4)]
    tracks = build_tracks(links)
    assert len(tracks) == 99 * 50 + 30 and all(t == sorted(t) for t in tracks)
    capped = build_tracks(links, max_tracks=530)
    assert [len(t) for t in capped[:30]] == [5] * 30 and len(capped) == 530
    first_pairs = np.array([t[0][0] for t in capped[30:]])
    # the 500 short ones come from the whole dive, not from its first ten pairs
    assert first_pairs.min() < 10 and first_pairs.max() > 88 and 35 < np.median(first_pairs) < 65
