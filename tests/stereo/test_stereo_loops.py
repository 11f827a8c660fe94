"""Loop-closure proposals and the propose / verify / optimise loop on a synthetic stereo survey with known truth."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_relative_prior_matches_truth_within_covariance(survey):
    s = survey
    T, C = relative_prior(s.dead_reckoning, 5, 60)
    e = np.linalg.inv(_true_rel(s, 5, 60)) @ T
    assert np.linalg.norm(e[:3, 3]) < 4 * np.sqrt(np.trace(C[3:, 3:]))


def test_close_loops_bounds_drift_and_closures_are_correct(survey):
    s = survey
    n = len(s.pairs)
    solve = pose_graph_solver(s.dead_reckoning, s.odometry_sigmas)
    init = solve([])
    alt = np.full(n, s.altitude_m)
    half = np.full(n, s.half_size_m)

    def verify(batch):
        return [verify_hypothesis(h, s.pairs[h.i], s.pairs[h.j], RelativePoseConfig(), 5.0) for h in batch]

    res = close_loops(init, alt, half, verify, solve, LoopConfig())
    assert len(res.constraints) > 50
    assert res.iterations[-1]["accepted"] == 0 or len(res.iterations) == LoopConfig().max_iterations
    errs = np.array([pose_error(c.cam_i_T_cam_j, _true_rel(s, c.i, c.j)) for c in res.constraints])
    correct = (errs[:, 0] < 0.05) & (errs[:, 1] < 1.0)
    assert correct.mean() >= 0.99, errs[~correct]
    ate_dr, ate_slam = _ate(s.dead_reckoning, s.truth), _ate(res.trajectory, s.truth)
    assert ate_slam < ate_dr / 5, (ate_dr, ate_slam)
    assert all(h.reason for h in res.hypotheses)
    # registration error of the closures' features (Williams 2010 fig 9b): SLAM << dead reckoning
    pts = lambda k: s.pairs[k].points_cam_m  # noqa: E731
    reg_slam = registration_errors(res.trajectory, res.hypotheses, pts)
    reg_dr = registration_errors(s.dead_reckoning, res.hypotheses, pts)
    # the SLAM figure sits at the noise floor of the points themselves (depth sigma ~1.6 cm at 2 m)
    assert np.median(reg_slam) < 0.02 and np.median(reg_dr) > 1.5 * np.median(reg_slam)
