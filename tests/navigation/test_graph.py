"""Truth-based tests of the navigation graph on the simulator's demo dive."""
import gtsam
import numpy as np
import pytest

from navigation import metrics
from navigation.config import NavConfig
from navigation.dead_reckoning import dead_reckon
from navigation.graph import BayesTreeCovariance, NavGraph, marginal_covariances, solve


@pytest.fixture(scope="module")
def graph_da(demo_sim):
    return NavGraph(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(), usbl_mode="descent_ascent")


@pytest.fixture(scope="module")
def runs(demo_sim, demo_closures, graph_da):
    lcs, wrong = demo_closures
    clean = [c for c, w in zip(lcs, wrong) if not w]
    dr = dead_reckon(demo_sim.nav, demo_sim.body_T_sensors, NavConfig())
    return {"dr": dr.camera, "with_wrong": graph_da.solve(lcs), "clean": graph_da.solve(clean, covariances=False)}


def test_slam_descent_ascent_with_closures_beats_dr_fivefold(demo_sim, runs):
    truth = demo_sim.truth_cam
    ate_dr = metrics.ate_m(runs["dr"], truth, align=True)
    ate_slam = metrics.ate_m(runs["with_wrong"].camera, truth, align=True)
    assert ate_dr > 0.2  # the demo dive's DR really drifts (compass deviation, DVL scale error)
    assert ate_slam <= ate_dr / 5, (ate_slam, ate_dr)


def test_wrong_closures_are_rejected_and_flagged(demo_sim, demo_closures, runs):
    _, wrong = demo_closures
    truth = demo_sim.truth_cam
    flags = runs["with_wrong"].loop_closure_outliers
    assert wrong.sum() == 15
    np.testing.assert_array_equal(flags, wrong)  # each wrong one flagged, no right one
    a = metrics.ate_m(runs["with_wrong"].camera, truth, align=True)
    b = metrics.ate_m(runs["clean"].camera, truth, align=True)
    assert abs(a - b) <= 0.1 * b
    assert runs["with_wrong"].report["loop_closure_outliers"] == 15


def test_covariances_are_consistent_with_closures(demo_sim, runs):
    n = metrics.nees(runs["with_wrong"].camera, demo_sim.truth_cam)
    assert n["inside_2sigma_share"] >= 0.90
    assert n["mean_nees"] < 6.0  # not grossly over-confident...
    assert n["mean_nees"] > 0.1  # ...nor uselessly pessimistic


def test_all_usbl_no_closures_within_usbl_noise_and_rejects_outliers(demo_sim):
    cfg = NavConfig()
    sol = solve(demo_sim.nav, demo_sim.body_T_sensors, cfg, usbl_mode="all")
    err = metrics.position_errors(sol.camera, demo_sim.truth_cam)
    horiz = np.linalg.norm(err[:, :2], axis=1)
    usbl_sigma_h = cfg.usbl_range_sigma_m  # the horizontal USBL noise is a few metres here
    assert np.sqrt(np.mean(horiz ** 2)) < usbl_sigma_h / 2
    assert horiz.max() < usbl_sigma_h
    # and its covariances are honest (the compass deviation is modelled as a random-walk bias)
    assert metrics.nees(sol.camera, demo_sim.truth_cam)["inside_2sigma_share"] >= 0.90
    true_out = demo_sim.errors.usbl_outlier
    assert true_out.sum() >= 1
    # the flagged fixes are exactly the simulated gross outliers (stamps compared)
    t_flag = sol.usbl.stamp_s[sol.usbl.outlier]
    t_true = demo_sim.nav.usbl.stamp_s[true_out]
    np.testing.assert_allclose(np.sort(t_flag), np.sort(t_true))


def test_usbl_modes_use_the_right_fixes(demo_sim, graph_da):
    img = demo_sim.nav.images.stamp_s
    used = np.array([r[5] >= 0 for r in graph_da.usbl_rows])
    t = np.array([r[0] for r in graph_da.usbl_rows])
    assert used.sum() > 5
    assert np.all((t[used] < img[0]) | (t[used] > img[-1]))


def test_isam2_matches_batch(demo_sim):
    a = solve(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(compute_covariances=False), usbl_mode="all")
    b = solve(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(solver="isam2", compute_covariances=False),
              usbl_mode="all")
    d = np.linalg.norm(a.camera.positions_xyz - b.camera.positions_xyz, axis=1)
    assert d.max() < 0.05


def _graph_with_closures(demo_sim, demo_closures, usbl_mode):
    """The navigation graph with the correct closures as Gaussian factors, and its optimum."""
    lcs, wrong = demo_closures
    g = NavGraph(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(), usbl_mode=usbl_mode)
    graph = gtsam.NonlinearFactorGraph(g.graph)
    for c, w in zip(lcs, wrong):
        if not w:
            graph.add(g.closure_factor(c, None))
    return g, graph, g.optimise(graph, g.initial)


def test_bulk_marginals_match_gtsam_marginals(demo_sim, demo_closures):
    """Compare on a small graph (the first 120 s of the dive) with loop closures."""
    g, graph, values = _graph_with_closures(demo_sim, demo_closures, "all")
    keys = [gtsam.symbol("x", i) for i in range(g.n)] + [gtsam.symbol("w", 0)]
    ours = marginal_covariances(graph, values, keys)
    ref = gtsam.Marginals(graph, values)
    for k in keys[:: 7] + keys[-2:]:
        np.testing.assert_allclose(ours[k], ref.marginalCovariance(k), rtol=1e-6, atol=1e-12)


def test_posterior_samples_match_gtsam_joint_marginals(demo_sim, demo_closures):
    """The samples' covariance of two poses far apart in time, whose correlation the marginals lack, against
    gtsam.Marginals.jointMarginalCovariance; the relative covariance the loop proposals use is far smaller than the
    sum of the two marginals."""
    lcs = demo_closures[0]
    _, graph, values = _graph_with_closures(demo_sim, demo_closures, "descent_ascent")
    ki, kj = gtsam.symbol("x", lcs[0].i), gtsam.symbol("x", lcs[0].j)
    btc = BayesTreeCovariance(graph, values)
    n = 4000
    draws = btc.samples([ki, kj], n, seed=3)
    assert draws[ki].shape == (n, 6)
    joint = np.cov(np.hstack([draws[ki], draws[kj]]).T, bias=True)
    ref = gtsam.Marginals(graph, values).jointMarginalCovariance(gtsam.KeyVector([ki, kj])).fullMatrix()
    # sampling error of a covariance entry ~ sqrt(2 / n) of the diagonal scale
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    assert np.max(np.abs(joint - ref) / scale) < 5 * np.sqrt(2 / n)
    # the same seed gives the same draws, whatever else is asked
    again = btc.samples([kj], n, seed=3)
    np.testing.assert_array_equal(again[kj], draws[kj])
    # relative position error of the two poses: far below what the two marginals alone imply
    Ti, Tj = values.atPose3(ki), values.atPose3(kj)
    A = Tj.between(Ti).AdjointMap()  # tangent error of pose i -> its effect in pose j's frame
    rel = draws[kj] - draws[ki] @ A.T
    var_rel = np.var(rel[:, 3:], axis=0).sum()
    var_sum = np.trace((A @ ref[:6, :6] @ A.T)[3:, 3:]) + np.trace(ref[6:, 6:][3:, 3:])
    assert var_rel < 0.25 * var_sum


def test_dr_reports_dropouts_and_bad_input(demo_sim):
    import copy

    nav = copy.deepcopy(demo_sim.nav)
    d = nav.dvl
    d.valid[600:700] = False  # a 20 s dropout at 5 Hz
    d.velocity_body_mps[50] = np.nan
    d.stamp_s[80] = d.stamp_s[79]  # duplicate
    d.stamp_s[[90, 91]] = d.stamp_s[[91, 90]]  # backwards
    r = dead_reckon(nav, demo_sim.body_T_sensors, NavConfig())
    c = r.report["counts"]
    assert c["dvl_dropouts"] == 1 and 19.5 < c["dvl_longest_gap_s"] < 21
    assert c["dvl_nan"] == 1 and c["dvl_duplicate"] == 1 and c["dvl_backwards"] == 1
    assert c["heading_wraps"] >= 0
    assert r.camera is not None and np.all(np.isfinite(r.camera.positions_xyz))


def test_python_and_cpp_factor_graphs_agree(demo_sim):
    """The C++ GPSFactor forms (default) and the Python CustomFactors (exact lever arms) give the same solution."""
    a = solve(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(compute_covariances=False), usbl_mode="all")
    b = solve(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(compute_covariances=False, python_factors=True),
              usbl_mode="all")
    d = np.linalg.norm(a.camera.positions_xyz - b.camera.positions_xyz, axis=1)
    assert d.max() < 0.1  # vs a 1-sigma of ~0.3 m with all USBL: the pre-rotated lever arm costs < 1/3 sigma
    assert np.median(d) < 0.05


def test_heading_wrap_representation_does_not_matter(demo_sim):
    """Headings in [0, 360) and in (-180, 180] give the same dead reckoning (unwrapped before interpolation)."""
    import copy

    nav = copy.deepcopy(demo_sim.nav)
    nav.attitude.heading_rad = np.angle(np.exp(1j * nav.attitude.heading_rad))
    a = dead_reckon(demo_sim.nav, demo_sim.body_T_sensors, NavConfig())
    b = dead_reckon(nav, demo_sim.body_T_sensors, NavConfig())
    assert a.report["counts"]["heading_wraps"] > 0  # the demo dive does cross north
    np.testing.assert_allclose(a.camera.positions_xyz, b.camera.positions_xyz, atol=1e-9)


def test_impossible_usbl_ranges_are_counted_and_dropped(demo_sim):
    import copy

    nav = copy.deepcopy(demo_sim.nav)
    nav.usbl.slant_range_m[3] = 1e5
    nav.usbl.position_ned_m[5] = np.nan
    g = NavGraph(nav, demo_sim.body_T_sensors, NavConfig(), usbl_mode="all")
    assert g.counts["usbl_impossible_range"] == 1 and g.counts["usbl_nan"] == 1
    assert len(g.usbl_rows) == len(nav.usbl.stamp_s) - 2


def test_isam2_with_closures_flags_the_same_outliers(demo_sim, demo_closures, runs):
    lcs, wrong = demo_closures
    g = NavGraph(demo_sim.nav, demo_sim.body_T_sensors, NavConfig(solver="isam2", compute_covariances=False))
    sol = g.solve(lcs)
    np.testing.assert_array_equal(sol.loop_closure_outliers, wrong)
    a = metrics.ate_m(sol.camera, demo_sim.truth_cam, align=True)
    b = metrics.ate_m(runs["with_wrong"].camera, demo_sim.truth_cam, align=True)
    assert abs(a - b) < 0.005
