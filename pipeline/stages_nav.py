"""Navigation stages of `seafloor process`: dead_reckoning and slam_initial.

Products (pipeline.dive names), the trajectories in every format of pipeline/nav_export.py (Dive.trajectory):
  dead_reckoning.{tum,csv,geojson,stereo_pose_est,vehicle_pose_est}
  slam_initial.{...}              the nav-only SLAM (DVL, depth, attitude, GPS, USBL as nav.usbl_mode says)
  slam_initial_residuals          per-sensor residuals and outlier flags (for `seafloor compare` plots)

Each report carries `consistency` (navigation/consistency.py: per-sensor variance factors of the residuals and
innovations, windowed USBL innovations) and `suggest`, the nav settings the data say are too optimistic
({"nav.usbl_range_sigma_m": 9.7}); each finding is also logged as a warning.
"""

from __future__ import annotations

import logging
import time

import numpy as np

logger = logging.getLogger(__name__)


DEAD_RECKON_SETTINGS = [
    "nav.dvl_velocity_sigma_mps", "nav.dvl_rate_hz", "nav.dvl_scale_sigma", "nav.dvl_max_gap_s",
    "nav.dvl_dropout_sigma_mps", "nav.depth_sigma_m", "nav.roll_pitch_sigma_deg", "nav.heading_sigma_deg",
    "nav.heading_bias_sigma_deg", "nav.usbl_range_sigma_m", "nav.usbl_sigma_m", "nav.usbl_max_range_m",
    "nav.gps_sigma_m", "nav.start_at",
]
"""What navigation.dead_reckoning.dead_reckon reads (check dead-reckons between USBL fixes with it)."""

DEAD_RECKONING_SETTINGS = DEAD_RECKON_SETTINGS + ["nav.usbl_bearing_sigma_deg", "nav.outlier_chi2_quantile"]
"""What the dead_reckoning stage reads: dead_reckon and navigation.consistency.dead_reckoning_consistency."""

NAV_GRAPH_SETTINGS = DEAD_RECKONING_SETTINGS + [
    "nav.estimate_heading_bias", "nav.heading_bias_interval_s", "nav.heading_bias_step_sigma_deg",
    "nav.odometry_rotation_sigma_deg", "nav.odometry_velocity_floor_mps", "nav.gps_max_depth_m", "nav.usbl_mode",
    "nav.robust_kernel", "nav.robust_k", "nav.max_pose_gap_s", "nav.solver", "nav.isam2_batch_poses",
    "nav.python_factors", "nav.max_iterations", "nav.relative_error_tol", "nav.robust_max_iterations",
    "nav.compute_covariances", "nav.posterior_samples",
]
"""What navigation.graph.NavGraph (which dead-reckons for its initial values), its solve and
navigation.consistency.graph_consistency read: every stage that builds the navigation graph declares these. The
metrics' settings (nav.rpe_distance_m, nav.crossover_radius_m) are evaluate's."""


def dead_reckoning(ctx) -> dict:
    from navigation.consistency import dead_reckoning_consistency
    from navigation.dead_reckoning import dead_reckon
    from core.errors import DiveLayoutError
    from pipeline.nav_export import write_dive_solution

    dive, cfg = ctx.dive, ctx.cfg.nav
    nav = dive.nav
    if nav.images is None or len(nav.images) == 0:
        raise DiveLayoutError(f"{dive.image_dir}: no stereo image pairs; the trajectory products are per pair")
    t = time.perf_counter()
    dr = dead_reckon(nav, dive.body_T_sensors, cfg)
    cons = dead_reckoning_consistency(dr, nav, dive.body_T_sensors, cfg)
    written = write_dive_solution(dive, "dead_reckoning", dr.camera, dr.at_images,
                                  stats={"solution": "dead_reckoning"})
    rep = {"n_poses": len(dr.camera), "wall_s": time.perf_counter() - t, **dr.report, "consistency": cons,
           "suggest": cons["suggest"], "outputs": written}
    for f in cons["findings"]:
        ctx.log.warning("dead_reckoning: %s", f)
    ctx.log.info("dead_reckoning: %d poses, %.0f m travelled, %d DVL dropouts (longest gap %.1f s), final 1-sigma "
                 "%.2f m", len(dr.camera), dr.report["travel_m"], dr.report["counts"]["dvl_dropouts"],
                 dr.report["counts"]["dvl_longest_gap_s"], max(dr.report["final_sigma_ne_m"]))
    return rep


def save_residuals(path, sol) -> None:
    """Per-sensor residuals of a NavSolution as .npz (read by `seafloor compare`)."""
    from core.atomic import atomic_path

    arrays = {}
    for name in ("usbl", "gps", "depth", "heading"):
        r = getattr(sol, name)
        if r is None:
            continue
        for k in ("stamp_s", "residual", "sigma", "chi2", "used", "outlier", "measured"):
            if getattr(r, k, None) is not None:
                arrays[f"{name}_{k}"] = np.asarray(getattr(r, k))
    if sol.loop_closures:
        arrays["lc_ij"] = np.array([[lc.i, lc.j] for lc in sol.loop_closures])
        arrays["lc_chi2"] = np.array([lc.chi2 for lc in sol.loop_closures])
        arrays["lc_outlier"] = np.array([lc.outlier for lc in sol.loop_closures])
        arrays["lc_translation_error_m"] = np.array([lc.translation_error_m for lc in sol.loop_closures])
        arrays["lc_rotation_error_deg"] = np.array([lc.rotation_error_deg for lc in sol.loop_closures])
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def slam_initial(ctx) -> dict:
    from navigation.consistency import graph_consistency
    from navigation.graph import NavGraph
    from core.errors import DiveLayoutError
    from pipeline.nav_export import write_dive_solution

    dive, cfg = ctx.dive, ctx.cfg.nav
    nav = dive.nav
    if nav.images is None or len(nav.images) == 0:
        raise DiveLayoutError(f"{dive.image_dir}: no stereo image pairs; the trajectory products are per pair")
    t = time.perf_counter()
    graph = NavGraph(nav, dive.body_T_sensors, cfg, usbl_mode=cfg.usbl_mode)
    sol = graph.solve()
    cons = graph_consistency(graph, sol)
    written = write_dive_solution(dive, "slam_initial", sol.camera, sol.at_images,
                                  stats={"solution": "slam_initial", "usbl_mode": cfg.usbl_mode})
    residuals = dive.path("slam_initial_residuals")
    save_residuals(residuals, sol)
    rep = {"n_poses": len(sol.camera), "wall_s": time.perf_counter() - t, **sol.report,
           "heading_bias_sigma_deg": sol.heading_bias_sigma_deg, "consistency": cons, "suggest": cons["suggest"],
           "outputs": written + [str(residuals.relative_to(dive.products))]}
    ctx.log.info("slam_initial: %d poses, USBL %s (%d used, %d outliers), heading bias %.2f deg, in %.1f s",
                 len(sol.camera), cfg.usbl_mode, sol.report["usbl_used"], sol.report["usbl_outliers"],
                 sol.heading_bias_deg, rep["wall_s"])
    for f in cons["findings"]:
        ctx.log.warning("slam_initial: %s", f)
    return rep


STAGES = [
    ("dead_reckoning", dead_reckoning, ["raw:*"],
     ["dead_reckoning.tum", "dead_reckoning.csv", "dead_reckoning.geojson"], DEAD_RECKONING_SETTINGS),
    ("slam_initial", slam_initial, ["raw:*"],
     ["slam_initial.tum", "slam_initial.csv", "slam_initial.geojson", "slam_initial_residuals"],
     NAV_GRAPH_SETTINGS),
]
