"""The bundle adjustment in windows (stereo.bundle.bundle_adjust_windows) against the whole problem, on a synthetic
lawnmower survey with a cross leg and known truth: the windows' solution must match the whole one, each solve must
stay within its window, and windows that are not joined must do visibly worse."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from navigation.metrics import ate_m
from core.frames import make_pose, rot_z
from core.trajectory import Trajectory
from stereo.bundle import (Link, NavFactors, bundle_adjust, bundle_adjust_windows, track_arrays, window_landmarks,
                           windows)
from stereo.config import BundleConfig
from stereo.synthetic import make_survey

# LM run to convergence in both, so that the comparison is of solutions, not of where each one stopped
CFG = BundleConfig(relative_error_tol=1e-6, max_iterations=100)
WINDOWED = replace(CFG, window_pairs=40, overlap_pairs=10, window_sweeps=1)


def _problem(seed: int = 2, sigma_px: float = 0.3):
    """(survey, links, start trajectory): links are the simulator's true correspondences between neighbours (up to
    2 pairs apart) and between pairs of different legs that share 30 landmarks (the closures); the start is the
    truth with a random-walk drift and per-pose noise, as a pose graph leaves it."""
    s = make_survey(seed=seed, sigma_px=sigma_px)
    n = len(s.pairs)
    links = []
    for i in range(n):
        for j in range(i + 1, n):
            common, a, b = np.intersect1d(s.landmark_ids[i], s.landmark_ids[j], return_indices=True)
            if (j - i <= 2 and len(common) >= 10) or (j - i > 10 and len(common) >= 30):
                links.append(Link(i, j, a, b))
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(scale=0.003, size=(n, 3)), axis=0)
    T = np.array([s.truth.world_T_x[k] @ make_pose(rot_z(np.radians(rng.normal(scale=0.2))),
                                                   walk[k] + rng.normal(scale=0.005, size=3)) for k in range(n)])
    cov = np.tile(np.diag([np.radians(0.3) ** 2] * 3 + [0.02 ** 2] * 3), (n, 1, 1))
    return s, links, Trajectory(s.truth.stamp_s, T, cov)


@pytest.fixture(scope="module")
def problem():
    return _problem()


def _ate_aligned(traj, truth):
    return ate_m(traj, truth, align=True)


def _differences(a, b):
    """Per-pose translation (m) and rotation (deg) between two trajectories."""
    dt = np.linalg.norm(a.world_T_x[:, :3, 3] - b.world_T_x[:, :3, 3], axis=1)
    R = np.einsum("nji,njk->nik", a.world_T_x[:, :3, :3], b.world_T_x[:, :3, :3])
    return dt, np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_windows_cover_the_dive_with_their_overlap():
    assert windows(42, 1500, 300) == [(0, 42)] and windows(5000, 0, 0) == [(0, 5000)]
    w = windows(119, 40, 10)
    assert w[0][0] == 0 and w[-1][1] == 119 and all(e - s == 40 for s, e in w)
    assert all(s1 <= e0 - 10 for (_, e0), (s1, _) in zip(w[:-1], w[1:]))
    with pytest.raises(ValueError, match="overlap_pairs"):
        windows(119, 40, 40)


def test_a_dive_within_one_window_is_solved_whole_as_before(problem):
    s, links, start = problem
    small = replace(BundleConfig(), max_iterations=3)
    assert len(start) <= small.window_pairs  # the default window holds this dive (and the tiny and demo ones)
    a = bundle_adjust(start, lambda k: s.pairs[k], links, s.rect, small)
    b = bundle_adjust(start, lambda k: s.pairs[k], links, s.rect, replace(small, window_pairs=0))
    assert a.windows == [] and np.array_equal(a.trajectory.world_T_x, b.trajectory.world_T_x)


def test_the_landmark_cap_bounds_each_window_not_the_dive(problem):
    """stereo.bundle.max_landmarks bounds one solve: a dive in windows keeps as many tracks per pair as a window
    does, so its windows are not thinned as the dive grows."""
    s, links, start = problem
    n, n_all = len(start), len(track_arrays(links))
    cap = n_all // 8
    assert window_landmarks(replace(WINDOWED, max_landmarks=cap), WINDOWED.window_pairs) == cap
    assert window_landmarks(replace(CFG, max_landmarks=cap), n) == cap  # whole: the cap is the dive's
    quick = replace(WINDOWED, max_landmarks=cap, max_iterations=2)
    part = bundle_adjust(start, lambda k: s.pairs[k], links, s.rect, quick)
    assert part.n_tracks == round(cap * n / WINDOWED.window_pairs) < n_all
    # each window sees at least its share of the cap (here more: 4 legs 1 m apart, so that a window's tracks reach
    # most of the survey); a cap on the whole dive left each window its share of that one cap
    seen = [w["landmarks"] for w in part.windows]
    assert all(cap <= m for m in seen), (cap, seen)
    old = bundle_adjust(start, lambda k: s.pairs[k], links, s.rect,
                        replace(quick, max_landmarks=round(cap * WINDOWED.window_pairs / n)))
    assert abs(old.n_tracks - cap) <= 2 and all(w["landmarks"] < m for w, m in zip(old.windows, seen))


def test_windows_match_the_whole_bundle_and_not_joining_them_does_not(problem):
    s, links, start = problem
    pairs = lambda k: s.pairs[k]  # noqa: E731
    whole = bundle_adjust(start, pairs, links, s.rect, CFG)
    part = bundle_adjust(start, pairs, links, s.rect, WINDOWED)
    # the same noise for all three (bundle_adjust reads it from the pilot; bundle_adjust_windows takes cfg's)
    assert part.sigma_px == whole.sigma_px and whole.sigma_pilot["sigma_px"] == whole.sigma_px
    alone = bundle_adjust_windows(start, pairs, links, s.rect,
                                  replace(WINDOWED, overlap_pairs=0, sigma_px=whole.sigma_px), separators=False)
    assert len(part.windows) == 4 * WINDOWED.window_sweeps and part.n_tracks == whole.n_tracks
    # each solve holds its window's poses free, and of the rest only the poses that share a landmark with it (a
    # neighbourhood on the seafloor, not the dive; here, 4 legs 1 m apart, that is most of the survey)
    assert all(w["free_poses"] == w["pairs"][1] - w["pairs"][0] <= WINDOWED.window_pairs for w in part.windows)
    t = track_arrays(links)
    track, pair, _ = t.observations()
    for w in part.windows:
        s0, e0 = w["pairs"]
        seen = np.isin(track, track[(pair >= s0) & (pair < e0)])
        outside = np.unique(pair[seen & ((pair < s0) | (pair >= e0))])
        assert w["future_poses"] == (outside >= e0).sum() and w["held"] == (outside < s0).sum(), w
    assert all(w["landmarks"] < 0.6 * whole.n_tracks for w in part.windows)
    ate_start, ate_whole = _ate_aligned(start, s.truth), _ate_aligned(whole.trajectory, s.truth)
    ate_part, ate_alone = _ate_aligned(part.trajectory, s.truth), _ate_aligned(alone.trajectory, s.truth)
    dt, dr = _differences(part.trajectory, whole.trajectory)
    dt_alone, _ = _differences(alone.trajectory, whole.trajectory)
    figures = (ate_start, ate_whole, ate_part, ate_alone, dt.max(), dr.max(), dt_alone.max())
    print('priors: ATE start, whole, windows, not joined; max difference m, deg; not joined m', figures)
    assert ate_whole < 0.5 * ate_start, figures
    # the stated tolerance: aligned ATE within 15 % of the whole bundle's (measured: 4.07 mm against 3.61 mm, from
    # 32 mm at the start), every pose within 12 mm and 0.1 deg of it (measured: 10.0 mm, 0.09 deg, a smooth bend;
    # 8.8 mm and 0.07 deg when the stereo was weighted at 0.7 px instead of the pilot's estimate of its 0.3 px)
    assert ate_part < 1.15 * ate_whole, figures
    assert dt.max() < 0.012 and dr.max() < 0.1, figures
    # windows joined by nothing but their own priors lose the tracks across their borders and the closures
    assert ate_alone > 1.3 * ate_whole and dt_alone.max() > 1.5 * dt.max(), figures


def test_windows_with_navigation_factors_between_nodes_and_bias_nodes(problem):
    """The navigation's own factors: body poses at every pair and one node between each two (a gap node), odometry
    between consecutive nodes, loose ties of the nodes to a bias node per 20 nodes chained by a random walk."""
    import gtsam

    s, links, start = problem
    n = len(s.pairs)
    X, W = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.W
    body_T_cam = make_pose(rot_z(0.1), [0.4, 0.05, 0.3])
    truth_body = s.truth.world_T_x @ np.linalg.inv(body_T_cam)
    rng = np.random.default_rng(1)

    def with_gap_nodes(body):  # pair k at node 2k, a node halfway between each two
        out = [body[0]]
        for k in range(1, len(body)):
            mid = body[k - 1].copy()
            mid[:3, 3] = 0.5 * (body[k - 1][:3, 3] + body[k][:3, 3])
            out += [mid, body[k]]
        return out

    nodes = with_gap_nodes(truth_body)
    nodes_start = with_gap_nodes(start.world_T_x @ np.linalg.inv(body_T_cam))
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    sig = np.array([np.radians(0.1)] * 3 + [0.004] * 3)
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(nodes[0]), gtsam.noiseModel.Diagonal.Sigmas(sig * 5)))
    for i, T in enumerate(nodes):
        v.insert(X(i), gtsam.Pose3(nodes_start[i]))
        if i:
            step = np.linalg.inv(nodes[i - 1]) @ T @ make_pose(rot_z(rng.normal(scale=sig[2])),
                                                                rng.normal(scale=sig[3:]))
            g.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), gtsam.Pose3(step), gtsam.noiseModel.Diagonal.Sigmas(sig)))
        g.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(T @ make_pose(np.eye(3), rng.normal(scale=0.02, size=3))),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([1.0] * 3 + [0.02] * 3))))
    loose = gtsam.noiseModel.Isotropic.Sigma(6, 10.0)
    n_bias = len(nodes) // 20 + 1
    for b in range(n_bias):
        v.insert(W(b), gtsam.Pose3())
        g.add(gtsam.BetweenFactorPose3(W(b - 1), W(b), gtsam.Pose3(), loose) if b else
              gtsam.PriorFactorPose3(W(0), gtsam.Pose3(), loose))
    for i in range(len(nodes)):
        g.add(gtsam.BetweenFactorPose3(X(i), W(i // 20), gtsam.Pose3(np.linalg.inv(nodes[i])), loose))
    nav = NavFactors(g, v, lambda k: X(2 * k), body_T_cam)
    pairs = lambda k: s.pairs[k]  # noqa: E731
    whole = bundle_adjust(start, pairs, links, s.rect, CFG, nav)
    part = bundle_adjust(start, pairs, links, s.rect, replace(WINDOWED, window_sweeps=2), nav)
    assert [w["sweep"] for w in part.windows] == [0] * 4 + [1] * 4
    # a window's free nodes: its pairs' and the gap nodes up to the next window's first pair, and its bias nodes
    assert all(w["free_poses"] <= 2 * (w["pairs"][1] - w["pairs"][0]) + 1 for w in part.windows)
    assert all(1 <= w["free_other"] <= 2 * WINDOWED.window_pairs // 20 + 2 for w in part.windows)
    ate_whole, ate_part = _ate_aligned(whole.trajectory, s.truth), _ate_aligned(part.trajectory, s.truth)
    dt, dr = _differences(part.trajectory, whole.trajectory)
    figures = (_ate_aligned(start, s.truth), ate_whole, ate_part, dt.max(), dr.max())
    print('navigation factors: ATE start, whole, windows; max difference m, deg', figures)
    # tolerance: aligned ATE within 50 % of the whole bundle's, every pose within 20 mm and 0.4 deg of it (measured:
    # 3.48 mm against 2.38 mm, 16.8 mm and 0.27 deg: the future's poses enter under priors, not their own odometry;
    # with the stereo at 0.7 px instead of the pilot's 0.3, both worse and closer: 3.64 against 2.82 mm)
    assert ate_part < 1.5 * ate_whole and dt.max() < 0.02 and dr.max() < 0.4, figures


@pytest.mark.parametrize("true_sigma_px", [0.3, 1.0])
def test_the_pilot_reads_the_stereo_noise_from_the_data(true_sigma_px):
    """The noise the bundle weighs the stereo with is the pixels' own, whatever sigma_px says (truth: the
    simulator's), and a bundle with it is at least as close to the truth as one with a wrong fixed sigma."""
    from stereo.bundle import estimate_sigma_px

    s, links, start = _problem(seed=3, sigma_px=true_sigma_px)
    pairs = lambda k: s.pairs[k]  # noqa: E731
    for start_sigma in (0.1, 3.0):  # far below and above the truth: the pilot's start does not decide
        est = estimate_sigma_px(start, pairs, links, s.rect, replace(CFG, sigma_px=start_sigma, sigma_pilot_pairs=60))
        assert est["pairs"][1] - est["pairs"][0] == 60 and est["observations"] > 2000, est
        assert abs(est["sigma_px"] / true_sigma_px - 1) < 0.15, (start_sigma, est)
    fixed = bundle_adjust(start, pairs, links, s.rect, replace(CFG, sigma_px=0.7, estimate_sigma=False))
    read = bundle_adjust(start, pairs, links, s.rect, replace(CFG, sigma_px=0.7))
    assert read.sigma_pilot["sigma_px"] == read.sigma_px and fixed.sigma_px == 0.7 and not fixed.sigma_pilot
    ate_fixed, ate_read = _ate_aligned(fixed.trajectory, s.truth), _ate_aligned(read.trajectory, s.truth)
    print("true sigma", true_sigma_px, "estimated", read.sigma_px, "ATE fixed 0.7 / estimated", ate_fixed, ate_read)
    assert ate_read < 1.05 * ate_fixed
