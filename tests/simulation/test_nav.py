"""Simulated navigation against its own truth: dead reckoning, compass deviation, rates, determinism, presets."""

import time

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

import simulation
from core.frames import rpy_to_matrix_batch

ONLY_DEVIATION = {"noise": {"dvl_sigma_mps": 0.0, "dvl_scale_error": 0.0, "roll_pitch_sigma_deg": 0.0,
                            "heading_sigma_deg": 0.0, "depth_sigma_m": 0.0}}


def reference_dead_reckoning(sim) -> tuple[np.ndarray, np.ndarray]:
    """Body positions at the DVL stamps from DVL + attitude + depth, integrating the DVL head's velocity.

    The DVL measures the velocity of its head (lever arm r): q' = R v_dvl, so integrate q and take p = q - R r.
    A cubic-spline antiderivative keeps the integration error far below the 1 mm being tested (trapezoid at 5 Hz
    leaves ~1.7 mm in the tiny dive's 1 m turns).
    """
    nav = sim.nav
    d, a = nav.dvl, nav.attitude
    R = rpy_to_matrix_batch(np.interp(d.stamp_s, a.stamp_s, a.roll_rad), np.interp(d.stamp_s, a.stamp_s, a.pitch_rad),
                            np.interp(d.stamp_s, a.stamp_s, np.unwrap(a.heading_rad)))
    v_world = np.einsum("nij,nj->ni", R, d.velocity_body_mps)
    r = sim.body_T_sensors["dvl"][:3, 3]
    T0 = sim.truth_body.world_T_x[0]
    q = T0[:3, 3] + T0[:3, :3] @ r + CubicSpline(d.stamp_s, v_world, axis=0).antiderivative()(d.stamp_s)
    return d.stamp_s, q - np.einsum("nij,j->ni", R, r)


def reference_depth(sim) -> tuple[np.ndarray, np.ndarray]:
    """Body-origin depth at the pressure sensor's stamps: its reading moved up the rotated lever arm."""
    nav = sim.nav
    a, z = nav.attitude, nav.depth
    R = rpy_to_matrix_batch(np.interp(z.stamp_s, a.stamp_s, a.roll_rad), np.interp(z.stamp_s, a.stamp_s, a.pitch_rad),
                            np.interp(z.stamp_s, a.stamp_s, np.unwrap(a.heading_rad)))
    return z.stamp_s, z.depth_m - (R @ sim.body_T_sensors["depth"][:3, 3])[:, 2]


def first_order_deviation_drift(sim, t: np.ndarray) -> np.ndarray:
    """What the compass deviation alone predicts: d(delta p)/dt = dev(t) * (z x v_world) in the horizontal."""
    dev = np.interp(t, sim.nav.attitude.stamp_s, sim.errors.compass_deviation_rad)
    v = sim.motion.velocity_world(t)
    rate = dev[:, None] * np.column_stack([-v[:, 1], v[:, 0]])
    return np.concatenate([[np.zeros(2)], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t)[:, None], axis=0)])


def crossovers(sim, t: np.ndarray, truth: np.ndarray, max_dist_m: float = 0.1, min_dt_s: float = 30.0):
    """Index pairs (i, j), t_i < t_j, where the true track passes the same spot twice: one pair per crossing."""
    w = np.where((t >= sim.motion.survey_window_s[0]) & (t <= sim.motion.survey_window_s[1]))[0]
    P = truth[w, :2]
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    T = t[w][None] - t[w][:, None]
    i, j = np.where((D < max_dist_m) & (T > min_dt_s))
    best: dict = {}
    for a, b in zip(i, j):
        key = tuple(np.round(P[a] / 0.5).astype(int))
        if key not in best or D[a, b] < D[best[key]]:
            best[key] = (a, b)
    pairs = np.array(list(best.values()), dtype=int).reshape(-1, 2)
    return w[pairs[:, 0]], w[pairs[:, 1]]


@pytest.fixture(scope="module")
def tiny_noise_free():
    return simulation.simulate_nav("tiny", 4, {"noise": {"enabled": False}})


def test_noise_free_dead_reckoning_reproduces_truth_to_1mm(tiny_noise_free):
    sim = tiny_noise_free
    t, p = reference_dead_reckoning(sim)
    err = np.linalg.norm(p - sim.motion.position(t), axis=1)
    assert len(t) > 100 and np.ptp(sim.motion.position(t)[:, :2], axis=0).min() > 2.0  # it did fly the loop
    assert err.max() < 1e-3, f"noise-free dead reckoning is off by up to {1000 * err.max():.2f} mm"
    tz, z = reference_depth(sim)
    assert np.abs(z - sim.motion.position(tz)[:, 2]).max() < 1e-6


def _navigation_dr_error(sim) -> float:
    from navigation import dead_reckoning as dr
    from navigation.config import NavConfig

    res = dr.dead_reckon(sim.nav, sim.body_T_sensors, NavConfig())
    traj = getattr(res, "body", res)
    truth = sim.motion.pose(traj.stamp_s)
    if traj.meta.get("frame") == "cam_left":
        truth = truth @ sim.body_T_sensors["cam_left"]
    # Horizontal shape of the track (the start comes from a position fix, tested by navigation itself).
    p = traj.positions_xyz[:, :2] - traj.positions_xyz[0, :2]
    q = truth[:, :2, 3] - truth[0, :2, 3]
    return float(np.linalg.norm(p - q, axis=1).max())


def test_noise_free_dead_reckoning_with_navigation_package():
    """The navigation package's own dead reckoning on the tiny dive, DVL at the body origin: 1 mm."""
    sim = simulation.simulate_nav("tiny", 4, {"noise": {"enabled": False},
                                              "lever_arms": {"body_T_dvl": [0, 0, 0, 0, 0, 0]}})
    err = _navigation_dr_error(sim)
    assert err < 1e-3, f"navigation.dead_reckoning is off by up to {1000 * err:.2f} mm (noise-free)"


def test_noise_free_dead_reckoning_with_navigation_package_and_dvl_lever_arm(tiny_noise_free):
    """With the default 0.35 m DVL lever arm the rotation term w x r is removed with w from attitude differences over
    +-1 s (navigation.dead_reckoning.angular_rate_body: the window that smooths compass noise on real dives), which
    lags in the tiny dive's 1 m turns: a centimetre, where the same dive with the DVL at the body origin is within
    1 mm (the test above). The bound catches a lever arm applied with the wrong sign or twice (decimetres)."""
    err = _navigation_dr_error(tiny_noise_free)
    assert err < 15e-3, f"navigation.dead_reckoning is off by up to {1000 * err:.2f} mm (noise-free)"


def test_drift_and_crossover_misclosures_follow_the_compass_deviation():
    sims = {A: simulation.simulate_nav("demo", 2, {"noise": {**ONLY_DEVIATION["noise"], "compass_deviation_deg": A}})
            for A in (2.0, 4.0)}
    misclosure = {}
    for A, sim in sims.items():
        t, p = reference_dead_reckoning(sim)
        truth = sim.motion.position(t)
        err = (p - truth)[:, :2]
        pred = first_order_deviation_drift(sim, t)
        drift = np.linalg.norm(err, axis=1)
        # The first-order prediction explains the drift (second-order terms stay within 5 % of it).
        assert drift.max() > 0.3, "a 2 deg deviation over a 130 m grid must drift by decimetres"
        assert np.abs(err - pred).max() < 0.05 * drift.max()
        i, j = crossovers(sim, t, truth)
        assert len(i) >= 4, "the demo grid must cross itself"
        mis = np.linalg.norm(err[j] - err[i], axis=1)
        mis_pred = np.linalg.norm(pred[j] - pred[i], axis=1)
        np.testing.assert_allclose(mis, mis_pred, rtol=0.1, atol=0.02)
        misclosure[A] = np.median(mis)
    # Twice the deviation, twice the misclosure (the deviation, not a rotation of the whole track, causes it).
    assert 1.8 < misclosure[4.0] / misclosure[2.0] < 2.2
    assert misclosure[2.0] > 0.2


def test_default_noise_misclosure_is_dominated_by_the_deviation():
    sim = simulation.simulate_nav("demo", 2)
    t, p = reference_dead_reckoning(sim)
    truth = sim.motion.position(t)
    err = (p - truth)[:, :2]
    pred = first_order_deviation_drift(sim, t)
    i, j = crossovers(sim, t, truth)
    mis = np.linalg.norm(err[j] - err[i], axis=1)
    mis_pred = np.linalg.norm(pred[j] - pred[i], axis=1)
    # DVL noise and its 0.3 % scale error add a few centimetres on top of the deviation's decimetres.
    assert np.median(np.abs(mis - mis_pred)) < 0.25 * np.median(mis_pred)
    no_dev = simulation.simulate_nav("demo", 2, {"noise": {"compass_deviation_deg": 0.0}})
    t2, p2 = reference_dead_reckoning(no_dev)
    err2 = (p2 - no_dev.motion.position(t2))[:, :2]
    i2, j2 = crossovers(no_dev, t2, no_dev.motion.position(t2))
    assert np.median(np.linalg.norm(err2[j2] - err2[i2], axis=1)) < 0.3 * np.median(mis)


def test_sensor_rates_noise_and_outliers():
    sim = simulation.simulate_nav("demo", 5)
    nav, cfg = sim.nav, sim.noise
    assert np.allclose(np.diff(nav.dvl.stamp_s), 1 / cfg.dvl_rate_hz)
    assert np.allclose(np.diff(nav.attitude.stamp_s), 1 / cfg.attitude_rate_hz)
    assert np.allclose(np.diff(nav.images.stamp_s), 0.5)
    # Depth noise ~ 5 mm.
    truth_depth = (sim.motion.position(nav.depth.stamp_s)
                   + sim.motion.rotation(nav.depth.stamp_s) @ sim.body_T_sensors["depth"][:3, 3])[:, 2]
    assert 0.003 < np.std(nav.depth.depth_m - truth_depth) < 0.007
    # Roll/pitch noise ~ 0.25 deg; heading error = deviation + 1 deg white noise.
    rpy = sim.motion.rpy(nav.attitude.stamp_s)
    assert 0.2 < np.degrees(np.std(nav.attitude.roll_rad - rpy[:, 0])) < 0.3
    head_err = np.angle(np.exp(1j * (nav.attitude.heading_rad - rpy[:, 2])))
    white = head_err - sim.errors.compass_deviation_rad
    assert 0.9 < np.degrees(np.std(white)) < 1.1
    assert 1.0 < np.degrees(np.abs(sim.errors.compass_deviation_rad).max()) < 4.0
    # USBL: a few percent of outliers, the rest within the 5 m / 5 deg noise.
    u = nav.usbl
    tr = sim.motion.position(u.stamp_s) + sim.motion.rotation(u.stamp_s) @ sim.body_T_sensors["usbl"][:3, 3]
    horiz = np.linalg.norm(u.position_ned_m[:, :2] - tr[:, :2], axis=1)
    out = sim.errors.usbl_outlier
    assert np.median(horiz[~out]) < 5.0 and (not out.any() or horiz[out].min() > 10.0)
    # GPS only at the surface; the DVL at 5 Hz with bottom lock below 40 m altitude.
    assert nav.gps is not None and np.all(sim.motion.position(nav.gps.stamp_s)[:, 2] < 0.2)
    assert nav.dvl.valid.mean() > 0.95
    # DVL velocities: the head's velocity in body axes, with the 0.3 % scale error.
    assert sim.errors.dvl_scale_error == pytest.approx(0.003)


def test_vehicle_holds_altitude_and_flies_the_plan():
    sim = simulation.simulate_nav("demo", 6)
    m = sim.motion
    on = (m.stamp_s >= m.survey_window_s[0]) & (m.stamp_s <= m.survey_window_s[1])
    alt = m.altitude_cam_m[on]
    assert 1.5 < np.median(alt) < 2.5 and alt.min() > 0.8
    v = np.linalg.norm(m.velocity_world(m.stamp_s[on])[:, :2], axis=1)
    assert abs(np.median(v) - 0.5) < 0.02
    rpy = np.degrees(m.rpy_rad[on])
    assert np.abs(rpy[:, 0]).max() < 5 and np.abs(rpy[:, 1]).max() < 10
    assert m.position_ned_m[0, 2] == pytest.approx(0.0, abs=0.05)  # starts at the surface
    assert m.position_ned_m[-1, 2] < 0.1  # and ends there
    assert sim.truth_cam.world_T_x.shape == (len(sim.images), 4, 4)
    np.testing.assert_allclose(sim.truth_cam.world_T_x, m.pose(sim.images.stamp_s) @ sim.body_T_sensors["cam_left"])


def test_deterministic_per_seed():
    a = simulation.simulate_nav("tiny", 11)
    b = simulation.simulate_nav("tiny", 11)
    c = simulation.simulate_nav("tiny", 12)
    np.testing.assert_array_equal(a.nav.dvl.velocity_body_mps, b.nav.dvl.velocity_body_mps)
    np.testing.assert_array_equal(a.terrain.depth_m, b.terrain.depth_m)
    np.testing.assert_array_equal(a.truth_cam.world_T_x, b.truth_cam.world_T_x)
    assert not np.array_equal(a.nav.dvl.velocity_body_mps, c.nav.dvl.velocity_body_mps)
    assert a.images.left == b.images.left


def test_presets_sizes():
    tiny = simulation.simulate_nav("tiny", 0)
    assert 35 <= len(tiny.images) <= 50
    assert tiny.calibration.image_size == (340, 256)
    hfov = 2 * np.degrees(np.arctan(tiny.calibration.image_size[0] / 2 / tiny.calibration.K_left[0, 0]))
    vfov = 2 * np.degrees(np.arctan(tiny.calibration.image_size[1] / 2 / tiny.calibration.K_left[1, 1]))
    assert 41 < hfov < 45 and 32 < vfov < 35
    assert tiny.calibration.baseline_m == pytest.approx(0.07, abs=0.001)
    assert tiny.nav.gps is None and not tiny.config.vehicle.descend
    demo = simulation.simulate_nav("demo", 0)
    assert 380 <= len(demo.images) <= 520 and demo.calibration.image_size == (680, 512)


def test_nav4h_is_fast_and_long():
    t0 = time.perf_counter()
    sim = simulation.simulate_nav("nav4h", 0)
    wall = time.perf_counter() - t0
    hours = (sim.truth_body.stamp_s[-1] - sim.truth_body.stamp_s[0]) / 3600
    assert 3.8 < hours < 4.2 and 24_000 < len(sim.truth_cam) < 28_000
    assert not sim.config.images
    assert wall < 30.0, f"nav4h took {wall:.1f} s"


def test_scale_presets_share_the_line_spacing_and_grow_in_extent():
    """dive1k, dive5k and dive4h (the scale benchmark) differ in extent only: the same legs' spacing both ways, the
    same camera, and about 1.2k, 5.7k and 26.7k pairs (the whole dive: 3.5-4 h)."""
    from simulation.presets import make_config

    cfgs = [make_config(p) for p in ("dive1k", "dive5k", "dive4h")]
    for c in cfgs:
        assert (c.camera.width_px, c.camera.height_px) == (340, 256) and c.images and c.survey.cross_lines
    spacing = [(c.survey.length_m / (c.survey.lines - 1), c.survey.width_m / (c.survey.lines - 1)) for c in cfgs]
    np.testing.assert_allclose(spacing, [spacing[0]] * 3, rtol=0.03)
    small = simulation.simulate_nav("dive1k", 0)
    assert 1_000 < len(small.truth_cam) < 1_400
    whole = simulation.simulate_nav("dive4h", 0)
    hours = (whole.truth_cam.stamp_s[-1] - whole.truth_cam.stamp_s[0]) / 3600
    assert 25_000 < len(whole.truth_cam) < 28_000 and 3.5 < hours < 4.0


def test_every_config_field_has_a_docstring():
    import dataclasses

    from core.dataclass_yaml import field_docs
    from simulation import config

    for cls in (config.TerrainConfig, config.SurveyConfig, config.VehicleConfig, config.CameraConfig,
                config.RenderConfig, config.NoiseConfig, config.SimConfig):
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in docs]
        assert not missing, f"{cls.__name__}: fields without a docstring: {missing}"


def test_overrides_and_unknown_keys():
    from core.errors import ConfigError
    from simulation.presets import make_config, parse_set

    cfg = make_config("demo", parse_set(["area_m=20", "lines=3", "noise.usbl_outlier_fraction=0.1",
                                         "resolution=340x256"]))
    assert cfg.survey.length_m == 20 and cfg.survey.width_m == 20 and cfg.survey.lines == 3
    assert cfg.noise.usbl_outlier_fraction == 0.1 and cfg.camera.width_px == 340
    with pytest.raises(ConfigError, match="did you mean length_m"):
        make_config("demo", parse_set(["survey.lenght_m=3"]))
    with pytest.raises(ConfigError, match="unknown preset"):
        make_config("huge")


def test_impossible_settings_are_config_errors():
    from core.errors import ConfigError

    with pytest.raises(ConfigError, match="aspect ratio"):
        simulation.simulate_nav("tiny", 0, {"camera": {"width_px": 300}})
    with pytest.raises(ConfigError, match="vehicle.speed_mps: must be positive"):
        simulation.simulate_nav("tiny", 0, {"vehicle": {"speed_mps": 0}})
    with pytest.raises(ConfigError, match="side_overlap"):
        simulation.simulate_nav("demo", 0, {"survey": {"lines": 0, "side_overlap": 1.0}})
