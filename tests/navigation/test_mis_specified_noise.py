"""Noise we did not choose: the simulated sensors worse than, or different from, NavConfig().

Navigation-only dives of the demo preset shrunk to an 8 x 8 m grid of 3 lines each way (275 s of vehicle time, 230
pairs; surface, descent to 30 m, survey, ascent), seeds 0-3, every case against the default NavConfig. Figures per
case: ATE (unaligned) of the dead reckoning and of the nav-only SLAM (stage slam_initial's default,
usbl_mode=descent_ascent), the share of poses inside the 2-sigma ellipsoid of their own covariance (mean over the
four seeds: per dive the errors are so correlated that the share is nearly all or nothing), and the USBL outlier
flags of the SLAM with every fix (usbl_mode=all). The table and the bands are in docs/navigation.md ("Mis-specified
noise"). Where a band cannot hold with the defaults, the tests show what navigation.consistency (the stage
reports' `consistency` and `suggest`) says instead.
"""

import numpy as np
import pytest

import simulation
from navigation import consistency, metrics
from navigation.config import NavConfig
from navigation.dead_reckoning import dead_reckon
from navigation.graph import NavGraph

SHORT = {"images": False, "survey": {"length_m": 8.0, "width_m": 8.0, "lines": 3}}
SEEDS = (0, 1, 2, 3)
CASES = {
    "default": {},
    "dvl_3x": {"dvl_sigma_mps": 0.009},
    "dvl_scale_1pc": {"dvl_scale_error": 0.01},
    "usbl_10m_3deg": {"usbl_range_sigma_m": 10.0, "usbl_bearing_sigma_deg": 3.0},
    "compass_deviation_4deg": {"compass_deviation_deg": 4.0},
    "compass_bias_4deg": {"compass_bias_deg": 4.0},
    "combined": {"dvl_sigma_mps": 0.009, "dvl_scale_error": 0.01, "usbl_range_sigma_m": 10.0,
                 "usbl_bearing_sigma_deg": 3.0, "compass_deviation_deg": 4.0},
}


def _run(noise: dict, seed: int, cfg: NavConfig | None = None, sim_overrides: dict | None = None) -> dict:
    sim = simulation.simulate_nav("demo", seed, {**(sim_overrides or SHORT), "noise": noise})
    cfg = cfg or NavConfig()
    truth = sim.truth_cam
    dr = dead_reckon(sim.nav, sim.body_T_sensors, cfg)
    g = NavGraph(sim.nav, sim.body_T_sensors, cfg, usbl_mode="descent_ascent")
    sol = g.solve()
    g_all = NavGraph(sim.nav, sim.body_T_sensors, cfg, usbl_mode="all")
    sol_all = g_all.solve(covariances=False)
    flagged = set(np.round(sol_all.usbl.stamp_s[sol_all.usbl.outlier], 3))
    true_out = set(np.round(sim.nav.usbl.stamp_s[sim.errors.usbl_outlier], 3))
    return {"ate_dr": metrics.ate_m(dr.camera, truth), "ate_slam": metrics.ate_m(sol.camera, truth),
            "in2_dr": metrics.nees(dr.camera, truth)["inside_2sigma_share"],
            "in2_slam": metrics.nees(sol.camera, truth)["inside_2sigma_share"],
            "outliers": len(true_out), "recalled": len(true_out & flagged), "false_flags": len(flagged - true_out),
            "slam_check": consistency.graph_consistency(g, sol),
            "dr_check": consistency.dead_reckoning_consistency(dr, sim.nav, sim.body_T_sensors, cfg)}


@pytest.fixture(scope="module")
def results():
    return {name: [_run(noise, s) for s in SEEDS] for name, noise in CASES.items()}


def _mean(rs, key):
    return float(np.mean([r[key] for r in rs]))


def _recall(rs):
    n = sum(r["outliers"] for r in rs)
    return sum(r["recalled"] for r in rs) / n


@pytest.mark.parametrize("case", ["default", "dvl_3x", "dvl_scale_1pc"])
def test_bands_hold_when_the_dvl_is_worse(results, case):
    """3x DVL white noise or a 1 % scale error (against 0.3 %): on this dive the compass deviation and the start
    fixes dominate, so every band of the default case holds: DR ATE <= 3.6 m (the GPS start offset: 0.3-3.3 m),
    SLAM ATE <= 1.1 m, DR 2-sigma share >= 0.95 (mean), SLAM >= 0.7 (mean; one of four default dives is
    over-confident, see docs), every true USBL outlier flagged, at most 1 false flag per dive, and no setting
    reported as optimistic."""
    rs = results[case]
    assert max(r["ate_dr"] for r in rs) <= 3.6
    assert max(r["ate_slam"] for r in rs) <= 1.1
    assert _mean(rs, "in2_dr") >= 0.95
    assert _mean(rs, "in2_slam") >= 0.7
    assert _recall(rs) == 1.0 and max(r["false_flags"] for r in rs) <= 1
    for r in rs:
        assert r["slam_check"]["suggest"] == {} and r["dr_check"]["suggest"] == {}, (r["slam_check"]["findings"],
                                                                                     r["dr_check"]["findings"])
    # the DVL's figures barely move the result: within 10 % of the default case's ATE, dive by dive
    for r, d in zip(rs, results["default"]):
        assert abs(r["ate_slam"] - d["ate_slam"]) <= 0.1 * d["ate_slam"] + 0.02


def test_usbl_worse_than_configured_is_reported_with_the_setting(results):
    """USBL 10 m range / 3 deg bearing against the configured 5 m / 5 deg: ATE and 2-sigma bands still hold (SLAM
    <= 0.8 m, SLAM 2-sigma share >= 0.85 mean; the depth sensor pins the line of sight's vertical part), but the
    outlier test, run with 5 m, flags good fixes (false flags up to 3 per dive, against 0-1 by default) and every
    dive's slam_initial report says nav.usbl_range_sigma_m should be 7-12 m (its variance factor's 99 % interval
    excludes 1). With that setting the false flags drop back (at most 1 per dive) and the check finds nothing."""
    rs = results["usbl_10m_3deg"]
    assert max(r["ate_slam"] for r in rs) <= 0.8
    assert _mean(rs, "in2_slam") >= 0.85
    assert _recall(rs) == 1.0
    assert sum(r["false_flags"] for r in rs) >= 3 > sum(r["false_flags"] for r in results["default"])
    for r in rs:
        u = r["slam_check"]["usbl"]["range"]
        assert not u["accepted"] and 1.4 < u["scale"] < 2.4
        assert 7.0 <= r["slam_check"]["suggest"]["nav.usbl_range_sigma_m"] <= 12.0
        assert any("nav.usbl_range_sigma_m" in f for f in r["slam_check"]["findings"])
    for r in results["default"]:
        assert r["slam_check"]["usbl"]["range"]["accepted"]
    fixed = [_run(CASES["usbl_10m_3deg"], s, NavConfig(usbl_range_sigma_m=r["slam_check"]["suggest"][
        "nav.usbl_range_sigma_m"])) for s, r in zip(SEEDS, rs)]
    assert max(f["false_flags"] for f in fixed) <= 1 and _recall(fixed) == 1.0
    for f in fixed:
        assert "nav.usbl_range_sigma_m" not in f["slam_check"]["suggest"]


@pytest.mark.parametrize("case,slam_band_holds,dr_band_holds", [("compass_deviation_4deg", False, False),
                                                                   ("compass_bias_4deg", True, True),
                                                                   ("combined", True, False)])
def test_compass_worse_than_configured(results, case, slam_band_holds, dr_band_holds):
    """A 4 deg compass deviation (heading-dependent, drifting) or a constant 4 deg misalignment on top of the
    default 2 deg deviation, against the 2 deg bias prior and 2 deg/60 s random walk the covariances assume. ATE
    stays within 1.3 m (SLAM) and 4 m (DR) and every true outlier is flagged (at most 3 false flags per dive). The
    2-sigma band (mean share >= 0.7 SLAM, >= 0.95 DR) fails for the heading-dependent deviation (SLAM 0.63, DR
    0.73: the deviation changes from leg to leg of 16 s, faster than the bias model follows) and for the DR of the
    combined case; the constant misalignment keeps the mean (0.75) but one dive of four falls to 0.00. On this 8 m
    grid a 4 deg heading error moves the track by decimetres, far inside the 5 m USBL noise, so no check can see
    it and none claims to (the 30 m grid test below shows the detection); what the report must not do is blame
    the DVL or, except in the combined case (whose USBL is 10 m), the USBL."""
    rs = results[case]
    assert max(r["ate_slam"] for r in rs) <= 1.3 and max(r["ate_dr"] for r in rs) <= 4.0
    assert _recall(rs) == 1.0 and max(r["false_flags"] for r in rs) <= 3
    assert (_mean(rs, "in2_slam") >= 0.7) == slam_band_holds
    assert (_mean(rs, "in2_dr") >= 0.95) == dr_band_holds
    if case != "combined":
        assert min(r["in2_slam"] for r in rs) < 0.5  # a dive whose covariance is far too optimistic
    for r in rs:
        for key in r["slam_check"]["suggest"]:
            assert key == "nav.usbl_range_sigma_m" and case == "combined", r["slam_check"]["findings"]
        assert not set(r["dr_check"]["suggest"]) & {"nav.dvl_scale_sigma", "nav.usbl_range_sigma_m"}


GRID_30M = {"images": False, "survey": {"length_m": 30.0, "width_m": 30.0, "lines": 2}}


@pytest.fixture(scope="module")
def grid30():
    return {name: [_run(noise, s, sim_overrides=GRID_30M) for s in (0, 2)]
            for name, noise in (("default", {}), ("compass_deviation_4deg", {"compass_deviation_deg": 4.0}))}


def test_compass_deviation_is_detected_on_a_larger_grid(grid30):
    """30 x 30 m, 2 lines each way (513 s): with a 4 deg compass deviation the DR is over-confident (true 2-sigma
    share 0.41 and 0.62, seeds 0 and 2) and its USBL innovations, averaged per minute against the DR covariance,
    reject it (p < 0.001, at most 5 of 8 windows inside 2 sigma): dead_reckoning's report says
    nav.heading_bias_sigma_deg: 4 (twice the default; not the DVL scale, which a fit of the track would blame). With the default noise (shares 1.00 and 0.91) it says nothing."""
    for r in grid30["compass_deviation_4deg"]:
        assert r["in2_dr"] < 0.7
        w = r["dr_check"]["usbl"]["windows"]
        assert not w["accepted"] and w["p_value"] < 1e-3 and w["inside_2sigma_share"] <= 0.65
        assert r["dr_check"]["suggest"] == {"nav.heading_bias_sigma_deg": 4.0}
        assert r["dr_check"]["findings"]
    for r in grid30["default"]:
        assert r["in2_dr"] > 0.9
        assert r["dr_check"]["usbl"]["windows"]["accepted"] and r["dr_check"]["suggest"] == {}
        assert r["slam_check"]["suggest"] == {}


def test_consistency_statistics_are_deterministic():
    a = _run(CASES["usbl_10m_3deg"], 1)
    b = _run(CASES["usbl_10m_3deg"], 1)
    assert a["slam_check"]["usbl"]["range"] == b["slam_check"]["usbl"]["range"]
    assert a["ate_slam"] == b["ate_slam"]
