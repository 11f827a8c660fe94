"""Stereo stages of `seafloor process`: colour_model, stereo_pairs, loop_closures, bundle_adjust.

Products (pipeline.dive names):
  colour_model           stereo.preprocess.ColourModel of the left camera
  pairs                  per pair (Dive.pair_product): points_cam_m, points_cov_m2, uv_left_px, descriptors, stamp_s,
                         feature_scale (+ uv_rect_left_px, uv_rect_right_px, n_left, n_right), keyed by item_key
  loop_closures          every verified hypothesis (core.formats.constraints), accepted or not, with reason
  pose_graph             covariances of the pose-graph SLAM and the inliers of the accepted closures
  registration_errors    per accepted closure, feature registration error under each trajectory
  visual_odometry        the accepted relative poses of consecutive pairs as feature links (inlier indices), and
                         every pair tried
  slam_pose_graph.*      navigation + visual loop closures
  slam.*                 refined by stereo bundle adjustment

Only `evaluate` compares them with truth/.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from pipeline.pair_products import pair_range_grid, pair_skip_reason, read_pair_product, write_pair_product
from pipeline.stages import forget_items, item_done, item_key, mark_item_done, reason_counts
from pipeline.stages_nav import NAV_GRAPH_SETTINGS

logger = logging.getLogger(__name__)

COLOUR_MODEL_SETTINGS = ["stereo.colour_model_images", "stereo.colour_correction", "stereo.frames.min_contrast",
                         "stereo.frames.dark_gain_max", "stereo.frames.max_saturated_share"]
"""What colour_model reads: the sample size, the kind of model and stereo.frames.assess's checks of each image."""

PAIR_SETTINGS = ["stereo.features", "stereo.matching", "stereo.frames", "stereo.calibration.rectify_alpha"]
"""What one pair's product depends on (stereo.pair.pair_problem and process_pair): its item key holds them."""

LOOP_SETTINGS = ["stereo.loops.min_index_gap", "stereo.loops.footprint_overlap", "stereo.loops.gate_sigma",
                 "stereo.loops.max_candidates_per_pair", "stereo.loops.max_iterations",
                 "stereo.loops.prior_gate_sigma", "stereo.loops.visual_odometry"]
"""What loop_closures reads of stereo.loops (stereo.loops.close_loops and the stage; not camera_fov_deg)."""


def _pairs(dive):
    pairs = dive.nav.images
    if pairs is None or len(pairs) == 0:
        from core.errors import DiveLayoutError

        raise DiveLayoutError(f"{dive.image_dir}: no stereo image pairs found")
    return pairs


def _pair_stems(pairs) -> list[str]:
    return [Path(name).stem for name in pairs.left]


# --- colour_model ---------------------------------------------------------------------------------------------

def _colour_grids_task(chunk: list[tuple[str, str | None]], bayer: str | None, levels=None,
                       frames_cfg=None) -> tuple[list[tuple], tuple[int, int] | None, dict]:
    """The colour model's statistics grids of some images ((index in chunk, grid, range grid or None) for those fit
    to learn from), the (H, W) they were made at, and {index: reason} for those that were not (unreadable, blank,
    over-exposed). chunk: (image path, its pair's stereo product or None), the product's points give the range
    grid."""
    import cv2

    from core.errors import SensorDataError
    from stereo.frames import assess
    from stereo.preprocess import ColourModel, load_raw_image, to_grey

    grids, shape, skipped = [], None, {}
    for k, (path, product) in enumerate(chunk):
        try:
            img = load_raw_image(path, bayer, levels=levels)
        except SensorDataError as e:
            skipped[k] = f"unreadable image: {e}"
            continue
        q = assess(to_grey(img), frames_cfg) if frames_cfg is not None else None
        if q is not None and not q.ok:
            skipped[k] = q.reason
            continue
        # statistics live on a 64 px grid: a quarter-size image is plenty and 16x cheaper to carry
        h, w = img.shape[:2]
        small = cv2.resize(img, (max(w // 4, 1), max(h // 4, 1)), interpolation=cv2.INTER_AREA)
        if shape is not None and small.shape[:2] != shape:
            skipped[k] = f"{path}: image is {w}x{h} px, unlike the others"
            continue
        shape = small.shape[:2]
        grid = ColourModel.statistics_grid(small)
        ranges = pair_range_grid(product, (w, h), grid.shape[:2]) if product else None
        grids.append((k, grid, ranges))
    return grids, shape, skipped


def colour_model(ctx) -> dict:
    """Learn the left camera's colour / lighting model over images sampled evenly through the dive."""
    from collections import Counter

    from core.errors import StageError
    from stereo.preprocess import ColourModel

    dive, cfg = ctx.dive, ctx.cfg.stereo
    pairs = _pairs(dive)
    n = min(max(cfg.colour_model_images, 1), len(pairs))
    idx = np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))
    alts = dive.nav.dvl.altitude_at(pairs.stamp_s[idx])
    paths = [str(dive.image_path(pairs.left[k])) for k in idx]
    by_range = cfg.colour_correction == "range"
    if cfg.colour_correction not in ("range", "altitude"):
        raise StageError(f"stereo.colour_correction = {cfg.colour_correction!r}: expected 'range' or 'altitude'")
    products = [str(dive.pair_product(Path(pairs.left[k]).stem)) if by_range else None for k in idx]
    jobs = list(zip(paths, products))
    # reading the images is the work: chunks of them on the cluster, the fit here
    starts = list(range(0, len(paths), 20))
    done = ctx.map(_colour_grids_task, [jobs[k:k + 20] for k in starts], dive.bayer, dive.image_levels, cfg.frames,
                   desc="colour model", unit="chunk")
    # the most common size is the camera's; an image of another size is skipped like an unreadable one
    sizes = Counter(shape for _, shape, _ in done if shape is not None)
    if not sizes:
        raise StageError(f"colour_model: none of the {len(paths)} sampled left images could be used "
                         f"({reason_counts(r for _, _, sk in done for r in sk.values())})")
    shape = sizes.most_common(1)[0][0]
    used, skipped = [], {}
    for start, (grids, sh, sk) in zip(starts, done):
        skipped.update({paths[start + k]: why for k, why in sk.items()})
        if sh == shape:
            used += [(start + k, g, r) for k, g, r in grids]
        else:
            skipped.update({paths[start + k]: "image size unlike the others" for k, _, _ in grids})
    used_alts = alts[[k for k, _, _ in used]]
    grids = [g for _, g, _ in used]
    n_ranged = sum(r is not None for _, _, r in used)
    if by_range:
        from stereo.preprocess import ray_scale_grid

        calib = dive.calibration
        model = ColourModel.fit_range(grids, [r for _, _, r in used], shape,
                                      ray_scale_grid(calib.K_left, calib.image_size, grids[0].shape[:2]), used_alts)
    else:
        model = ColourModel.fit_grids(grids, shape, used_alts)
    model.save(dive.path("colour_model"))
    res = {"n_images": len(used), "n_skipped": len(skipped), "skipped_reasons": reason_counts(skipped.values()),
           "skipped": [{"item": f"image {Path(p).name}", "reason": why} for p, why in skipped.items()],
           "atten_per_m": model.atten_per_m.tolist(), "ref_altitude_m": model.ref_altitude_m, "kind": model.kind}
    if model.kind == "range":
        res.update({"n_images_with_range": n_ranged, "range_ref_m": model.range_ref_m,
                    "range_min_m": float(np.min(model.range_lo_m)), "range_max_m": float(np.max(model.range_hi_m))})
        res["summary"] = (f"range-aware colour model from {len(used)} images ({len(skipped)} skipped; "
                          f"{n_ranged} with the ranges of their stereo points, the rest at their altitude), "
                          f"ranges {res['range_min_m']:.1f}-{res['range_max_m']:.1f} m")
    else:
        res["summary"] = (f"altitude colour model from {len(used)} images ({len(skipped)} skipped), attenuation "
                          f"{', '.join(f'{a:.2f}' for a in model.atten_per_m)} per m (red, green, blue)")
    return res


# --- stereo_pairs ---------------------------------------------------------------------------------------------

def _pair_task(item: tuple, calib, cfg, bayer: str | None, levels=None) -> dict:
    """One pair: load, check, SIFT, match, triangulate, write. Top-level so that Dask can pickle it.

    item: (left image, right image, product path, stamp_s[, key]); with its item_key, a product made from the same
    inputs and settings is kept (and its key written once the product is), without one it is always made.

    A pair that cannot be used (an image unreadable, the wrong size, blank, over-exposed, too few points) is
    written as a `StereoPoints.skipped` product with its reason: later stages pass over it, and a rerun with the
    same key does not try it again."""
    from core.errors import SensorDataError
    from stereo.features import feature_scale
    from stereo.pair import StereoPoints, pair_problem, process_pair
    from stereo.preprocess import load_raw_grey

    left_path, right_path, out_path, stamp, *rest = item
    key = rest[0] if rest else None
    if key is not None and item_done([out_path], key):
        return {"existing": True, "skip_reason": pair_skip_reason(out_path)}
    t0 = time.perf_counter()
    scale = feature_scale(calib.image_size[0], cfg.features)
    sp = None
    try:
        # features need grey only: no float colour image of the left camera
        left = load_raw_grey(left_path, bayer, levels)
        right = load_raw_grey(right_path, None, levels)
    except SensorDataError as e:
        sp = StereoPoints.skipped(f"unreadable image: {e}", stamp, scale)
    t1 = time.perf_counter()
    if sp is None:
        reason, gains = pair_problem(left, right, calib, cfg)
        sp = (StereoPoints.skipped(reason, stamp, scale) if reason
              else process_pair(left, right, calib, cfg, stamp, gains=gains))
    t2 = time.perf_counter()
    write_pair_product(out_path, sp)
    if key is not None:
        mark_item_done([out_path], key)
    return {"existing": False, "n_points": len(sp), "n_left": sp.n_left, "n_right": sp.n_right,
            "skip_reason": sp.skip_reason, "time_s": (t1 - t0, t2 - t1, time.perf_counter() - t2)}


def _pair_key(left: Path, right: Path, stamp: float, calib, levels, bayer: str | None, settings: dict) -> str:
    """The item key of one pair's product: the pair (its images' names, size and mtime, its stamp), the calibration,
    the image levels and Bayer pattern, and the settings of PAIR_SETTINGS. A missing image is left out of the
    inputs (the pair is then skipped as unreadable), so its appearing changes the key."""
    from core.image_source import image_exists  # a file, or an image inside a ROS bag

    arrays = [np.asarray(a, float) for a in (calib.K_left, calib.dist_left, calib.K_right, calib.dist_right,
                                              calib.right_R_left, calib.right_t_left_m)]
    return item_key({"left": left.name, "right": right.name, "stamp_s": stamp}, *arrays,
                    (calib.image_size, calib.image_size_right), levels, bayer, settings,
                    inputs=[p for p in (left, right) if image_exists(p)])


def stereo_pairs(ctx) -> dict:
    """SIFT stereo per pair -> Dive.pair_product(left stem); a pair whose product was made from the same inputs and
    settings (its item key) is kept, so an interrupted run resumes and a changed setting remakes every pair."""
    dive, cfg = ctx.dive, ctx.cfg.stereo
    pairs = _pairs(dive)
    calib = dive.calibration
    if ctx.force:
        for p in dive.path("pairs").glob("*.npz"):
            p.unlink()
    settings = ctx.item_settings(*PAIR_SETTINGS)
    levels, bayer = dive.image_levels, dive.bayer
    items = []
    for l, r, t in zip(pairs.left, pairs.right, pairs.stamp_s):
        lp, rp, out = dive.image_path(l), dive.image_path(r), dive.pair_product(Path(l).stem)
        items.append((str(lp), str(rp), str(out), float(t), _pair_key(lp, rp, float(t), calib, levels, bayer,
                                                                        settings)))
    forget_items(ctx, [it[2] for it in items])
    results = ctx.map(_pair_task, items, calib, cfg, bayer, levels, desc="stereo pairs", unit="pair")
    done = [r for r in results if not r["existing"]]
    skipped = {k: r["skip_reason"] for k, r in enumerate(results) if r["skip_reason"]}
    for k, why in list(skipped.items())[:20]:
        ctx.log.warning("stereo_pairs: pair %s skipped: %s", Path(items[k][0]).name, why)
    if len(skipped) > 20:
        ctx.log.warning("stereo_pairs: ... and %d more pairs skipped (reports/stereo_pairs.json lists them all)",
                        len(skipped) - 20)
    if len(skipped) == len(items):
        from core.errors import StageError

        raise StageError(f"stereo_pairs: none of the {len(items)} pairs could be used "
                         f"({reason_counts(skipped.values())}); check images.white_level and the calibration")
    pts = [r["n_points"] for r in done if not r["skip_reason"]]
    busy = np.sum([r["time_s"] for r in done], axis=0) if done else np.zeros(3)
    return {"n_pairs": len(items), "n_processed": len(done), "n_existing": len(items) - len(done),
            "n_skipped": len(skipped), "skipped_reasons": reason_counts(skipped.values()),
            "skipped": [{"item": f"pair {Path(items[k][0]).stem}", "reason": why} for k, why in skipped.items()],
            "worker_time_s": {"load": float(busy[0]), "stereo": float(busy[1]), "write": float(busy[2])},
            "points_per_pair_median": float(np.median(pts)) if pts else None,
            "points_per_pair_min": int(min(pts)) if pts else None,
            "summary": f"{len(items)} pairs ({len(items) - len(done)} already done, {len(skipped)} skipped), "
                       f"median {np.median(pts) if pts else float('nan'):.0f} points per pair"}


# --- loop_closures --------------------------------------------------------------------------------------------

def _write_nav(ctx, name: str, cam) -> list[str]:
    """A camera trajectory in every navigation format (pipeline.nav_export), as the navigation stages write theirs."""
    from core.trajectory import Trajectory
    from pipeline.nav_export import write_dive_solution

    dive = ctx.dive
    body_T_cam = dive.body_T_sensors.get("cam_left", np.eye(4))
    body = Trajectory(cam.stamp_s, cam.world_T_x @ np.linalg.inv(body_T_cam), None, cam.ids, {"frame": "body"})
    return write_dive_solution(dive, name, cam, body, stats={"solution": name})


def _verify_task(h, pair_files: list[str], rp_cfg, gate_sigma: float):
    from stereo.loops import verify_hypothesis

    return verify_hypothesis(h, read_pair_product(pair_files[h.i]), read_pair_product(pair_files[h.j]), rp_cfg,
                             gate_sigma)


def _vo_task(ij: tuple[int, int], pair_files: list[str], rp_cfg):
    from stereo.relative_pose import relative_pose

    i, j = ij
    return relative_pose(read_pair_product(pair_files[i]), read_pair_product(pair_files[j]), rp_cfg, i, j)


def _solver(ctx, n_pairs: int):
    """(initial trajectory, solve(constraints), name): the navigation graph (built once, re-solved with each new set
    of closures), or an odometry pose graph over slam_initial.tum when the navigation graph cannot be used."""
    from core.trajectory import read_tum
    from navigation.graph import NavGraph

    try:
        g = NavGraph(ctx.dive.nav, ctx.dive.body_T_sensors, ctx.cfg.nav)

        def solve(constraints):
            return g.solve(list(constraints)).camera

        initial = solve([])
        if len(initial) == n_pairs:
            return initial, solve, "navigation.graph"
        why = f"navigation.graph returned {len(initial)} camera poses for {n_pairs} pairs"
    except (RuntimeError, ValueError) as e:  # e.g. gtsam IndeterminateLinearSystem on a dive without USBL
        why = f"navigation.graph failed: {str(e).strip().splitlines()[0][:200]}"
    from stereo.loops import odometry_pose_graph

    init_path = ctx.dive.require("slam_initial.tum")
    init = read_tum(init_path)
    if len(init) != n_pairs:
        from core.errors import StageError

        raise StageError(f"{init_path}: has {len(init)} poses, expected one per pair ({n_pairs})")
    steps = np.linalg.norm(np.diff(init.world_T_x[:, :3, 3], axis=0), axis=1)
    # dead-reckoning-like step noise: 0.1 deg per step and 1% of the step + 2 mm
    sig = np.column_stack([np.full((len(steps), 3), np.radians(0.1)),
                           np.repeat((0.01 * steps + 0.002)[:, None], 3, axis=1)])
    solve = odometry_pose_graph(init, sig, np.array([np.radians(0.5)] * 3 + [0.5] * 3))
    ctx.log.warning("loop_closures: %s; using an odometry pose graph over %s instead (not georeferenced by USBL)",
                    why, init_path.name)
    return solve([]), solve, f"odometry_pose_graph ({why})"


def _footprints(sp_list_alt: np.ndarray, calib) -> np.ndarray:
    w, h = calib.image_size
    fx, fy = calib.K_left[0, 0], calib.K_left[1, 1]
    half_angle = min(np.arctan2(w / 2, fx), np.arctan2(h / 2, fy))
    return sp_list_alt * np.tan(half_angle)


def loop_closures(ctx) -> dict:
    """Propose / verify / optimise visual loop closures -> loop_closures, pose_graph, visual_odometry,
    registration_errors and the slam_pose_graph trajectory."""
    from core.formats.constraints import LoopClosureRow, write_loop_closures_csv
    from core.measurements import RelativePoseConstraint
    from core.trajectory import read_tum
    from core.atomic import atomic_path, atomic_write_text
    from stereo.bundle import Link
    from stereo.loops import close_loops, registration_errors

    dive, cfg = ctx.dive, ctx.cfg.stereo
    pairs = _pairs(dive)
    n = len(pairs)
    pair_files = [str(dive.pair_product(s)) for s in _pair_stems(pairs)]
    alt = np.full(n, np.nan)
    for k, f in enumerate(pair_files):
        sp = read_pair_product(f, geometry_only=True)  # the descriptors are five sixths of the bytes
        if len(sp) >= 10:
            alt[k] = float(np.median(sp.points_cam_m[:, 2]))
    half = _footprints(alt, dive.calibration)
    initial, solve, solver_name = _solver(ctx, n)
    fixed: list[RelativePoseConstraint] = []
    vo = []
    if cfg.loops.visual_odometry:
        vo = ctx.map(_vo_task, [(k, k + 1) for k in range(n - 1)], pair_files, cfg.relative_pose,
                     desc="visual odometry", unit="pair")
        fixed = [RelativePoseConstraint(r.i, r.j, r.cam_i_T_cam_j, r.covariance, "visual_odometry", r.n_inliers)
                 for r in vo if r.accepted]
    # the accepted links between consecutive pairs, for the bundle adjustment's tracks (the same _vo_task)
    with atomic_path(dive.path("visual_odometry")) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **_pack_links([Link(r.i, r.j, r.inliers_i, r.inliers_j) for r in vo if r.accepted]),
                     tried=np.array([(r.i, r.j) for r in vo], np.int64).reshape(-1, 2))

    def verify(batch):
        return ctx.map(_verify_task, batch, pair_files, cfg.relative_pose, cfg.loops.prior_gate_sigma,
                       desc="loop closures", unit="hypothesis")

    res = close_loops(initial, alt, half, verify, solve, cfg.loops, fixed)
    traj = res.trajectory if (res.constraints or fixed) else (solve(fixed) if fixed else initial)
    stamps = pairs.stamp_s
    rows = [LoopClosureRow(RelativePoseConstraint(h.i, h.j, h.cam_i_T_cam_j, h.covariance, "visual", h.n_inliers),
                           float(stamps[h.i]), float(stamps[h.j]), h.accepted, h.reason) for h in res.hypotheses]
    write_loop_closures_csv(dive.path("loop_closures"), rows)
    written = _write_nav(ctx, "slam_pose_graph", traj)
    acc = [h for h in res.hypotheses if h.accepted]
    with atomic_path(dive.path("pose_graph")) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, covariance=traj.covariance if traj.covariance is not None else np.zeros((0, 6, 6)),
                     closure_ij=np.array([[h.i, h.j] for h in acc], dtype=np.int64).reshape(-1, 2),
                     inliers_i=np.concatenate([h.inliers_i for h in acc]) if acc else np.zeros(0, np.int64),
                     inliers_j=np.concatenate([h.inliers_j for h in acc]) if acc else np.zeros(0, np.int64),
                     inlier_counts=np.array([len(h.inliers_i) for h in acc], dtype=np.int64))
    # the loop-closure feature registration error under each trajectory (Williams 2010 fig. 9b)
    cache: dict[int, np.ndarray] = {}

    def pts(k: int) -> np.ndarray:
        if k not in cache:
            cache[k] = read_pair_product(pair_files[k], geometry_only=True).points_cam_m
        return cache[k]

    trajs = {"slam_initial": initial, "slam_pose_graph": traj}
    dr_path = dive.trajectory("dead_reckoning")
    if dr_path.exists():
        dr = read_tum(dr_path)
        if len(dr) == n:
            trajs = {"dead_reckoning": dr, **trajs}
    reg = {name: registration_errors(t, acc, pts) for name, t in trajs.items()}
    lines = ["i,j," + ",".join(f"{k}_m" for k in reg)]
    for k, h in enumerate(acc):
        lines.append(f"{h.i},{h.j}," + ",".join(f"{reg[name][k]:.6f}" for name in reg))
    atomic_write_text(dive.path("registration_errors"), "\n".join(lines) + "\n")
    reasons: dict[str, int] = {}
    for h in res.hypotheses:
        key = h.reason.split(":")[0].split("(")[0].strip()
        reasons[key] = reasons.get(key, 0) + 1
    verify_times = [h.time_s for h in res.hypotheses]
    out = {"outputs": written, "solver": solver_name, "n_hypotheses": len(res.hypotheses), "n_accepted": len(acc),
           "rounds": res.iterations, "reasons": reasons, "n_visual_odometry": len(fixed),
           "verify_time_s_median": float(np.median(verify_times)) if verify_times else None,
           "registration_error_median_m": {k: float(np.median(v)) if len(v) else None for k, v in reg.items()}}
    reg_pg = out["registration_error_median_m"].get("slam_pose_graph")
    out["summary"] = (f"{len(acc)} of {len(res.hypotheses)} loop closures accepted in {len(res.iterations)} rounds, "
                      + ("no registration error (no closure)" if reg_pg is None
                         else f"registration error median {reg_pg * 1000:.1f} mm"))
    return out


# --- bundle_adjust --------------------------------------------------------------------------------------------

def _bundle_nav(dive, cfg, n_pairs: int):
    """(NavFactors, camera trajectory, description): the navigation graph's factors with its loop-closure solution
    as the starting point, or (None, None, why) when the navigation graph cannot be used."""
    import gtsam

    from core.formats.constraints import read_loop_closures_csv
    from navigation.graph import NavGraph
    from stereo.bundle import NavFactors

    try:
        closures = [r.constraint for r in read_loop_closures_csv(dive.require("loop_closures")) if r.accepted]
        g = NavGraph(dive.nav, dive.body_T_sensors, cfg.nav)
        sol = g.solve(closures)
        cam = sol.camera
        if len(cam) != n_pairs:
            return None, None, f"navigation.graph returned {len(cam)} camera poses for {n_pairs} pairs"
        X = gtsam.symbol_shorthand.X
        values = gtsam.Values(g.initial)
        for i in range(g.n):
            values.update(X(i), gtsam.Pose3(sol.body.world_T_x[i]))
        nodes = np.asarray(g.image_nodes, int)
        return (NavFactors(g.graph, values, lambda k: X(int(nodes[k])), np.asarray(g.body_T["cam_left"], float)),
                cam, f"navigation.graph factors ({g.graph.size()})")
    except (RuntimeError, ValueError) as e:  # e.g. gtsam IndeterminateLinearSystem on a dive without USBL
        return None, None, f"navigation.graph failed: {str(e).strip().splitlines()[0][:200]}"


def _pack_links(links) -> dict:
    """Links as a few flat arrays (one pickle of four arrays, not thousands of small objects)."""
    counts = np.array([len(ln.idx_i) for ln in links], np.int64)
    cat = (lambda xs: np.concatenate(xs).astype(np.int64)) if links else (lambda xs: np.zeros(0, np.int64))
    return {"ij": np.array([(ln.i, ln.j) for ln in links], np.int64).reshape(-1, 2), "counts": counts,
            "idx_i": cat([ln.idx_i for ln in links]), "idx_j": cat([ln.idx_j for ln in links])}


def _unpack_links(packed: dict) -> list:
    from stereo.bundle import Link

    off = np.concatenate([[0], np.cumsum(packed["counts"])])
    return [Link(int(i), int(j), packed["idx_i"][off[k]:off[k + 1]], packed["idx_j"][off[k]:off[k + 1]])
            for k, (i, j) in enumerate(packed["ij"])]


def _bundle_solve(root: str, products: str, cfg, pg, packed_links: dict, pair_files: list[str], n_closures: int):
    """bundle_adjust's serial part (a task: it opens the dive itself): tracks, the factor graph with the
    navigation's factors, GTSAM's optimisation and the closures' registration errors.

    Returns (BundleResult, registration errors, how the navigation entered, a warning or None, the starting
    trajectory)."""
    from core.trajectory import Trajectory
    from pipeline.dive import Dive
    from core.errors import StageError
    from stereo.bundle import bundle_adjust as run_bundle
    from stereo.loops import registration_errors
    from stereo.pair import feature_rectification

    dive = Dive(root, products)
    links = _unpack_links(packed_links)
    _, rect = feature_rectification(dive.calibration, cfg.stereo)
    cache: dict = {}

    def load(k: int):
        if k not in cache:
            cache[k] = read_pair_product(pair_files[k], geometry_only=True)
        return cache[k]

    # closures name features by index: pair products remade since (stereo_pairs alone, then --from bundle_adjust)
    # would be read at the wrong points, or past their end
    for ln in links[:n_closures]:
        for k, idx in ((ln.i, ln.idx_i), (ln.j, ln.idx_j)):
            if len(idx) and int(idx.max()) >= len(load(k)):
                raise StageError(f"{dive.path('pose_graph', make_parent=False)}: closure {ln.i}-{ln.j} uses "
                                 f"feature {int(idx.max())} of {pair_files[k]}, which has {len(load(k))} points: "
                                 "the loop closures were made from other pair products; run again from "
                                 "loop_closures")
    nav, cam, nav_how = _bundle_nav(dive, cfg, len(pg))
    warning = None
    if nav is None:
        warning = nav_how
        nav_how = f"pose-graph SLAM priors ({nav_how})"
    else:
        pg = Trajectory(pg.stamp_s, cam.world_T_x, cam.covariance, pg.ids, pg.meta)
    res = run_bundle(pg, load, links, rect, cfg.stereo.bundle, nav)

    class _R:  # registration_errors wants accepted results with inlier indices
        def __init__(self, ln):
            self.i, self.j, self.inliers_i, self.inliers_j, self.accepted = ln.i, ln.j, ln.idx_i, ln.idx_j, True

    pts = lambda k: load(k).points_cam_m  # noqa: E731
    reg = registration_errors(res.trajectory, [_R(ln) for ln in links[:n_closures]], pts)
    return res, reg, nav_how, warning, pg


def bundle_adjust(ctx) -> dict:
    """Stereo bundle adjustment over feature tracks of neighbouring pairs and loop closures -> the slam
    trajectory."""
    from core.trajectory import read_tum
    from stereo.bundle import Link

    dive, cfg = ctx.dive, ctx.cfg.stereo
    pairs = _pairs(dive)
    n = len(pairs)
    pg = read_tum(dive.require("slam_pose_graph.tum"))
    if not cfg.bundle.enabled:
        written = _write_nav(ctx, "slam", pg)
        return {"enabled": False, "outputs": written,
                "summary": "bundle adjustment off: nav/slam.* = nav/slam_pose_graph"}
    pair_files = [str(dive.pair_product(s)) for s in _pair_stems(pairs)]
    with np.load(dive.require("pose_graph")) as z:
        cov = z["covariance"]
        ij, ii, jj, counts = z["closure_ij"], z["inliers_i"], z["inliers_j"], z["inlier_counts"]
    if len(cov) == n:
        pg.covariance = cov
    links: list[Link] = []
    off = np.concatenate([[0], np.cumsum(counts)])
    for k, (i, j) in enumerate(ij):
        links.append(Link(int(i), int(j), ii[off[k]:off[k + 1]], jj[off[k]:off[k + 1]]))
    neighbours = [(k, k + d) for k in range(n) for d in range(1, cfg.bundle.neighbour_links + 1) if k + d < n]
    t_links = time.perf_counter()
    # links that loop_closures' visual odometry made already (same pairs, same settings) are not made again
    with np.load(dive.require("visual_odometry")) as z:
        made = {k: z[k] for k in z.files}
    tried = {(int(i), int(j)) for i, j in made.pop("tried")}
    vo = ctx.map(_vo_task, [ij for ij in neighbours if ij not in tried], pair_files, cfg.relative_pose,
                 desc="bundle tracks", unit="pair")
    new = {(r.i, r.j): Link(r.i, r.j, r.inliers_i, r.inliers_j) for r in vo if r.accepted}
    wanted = set(neighbours)
    new.update({(ln.i, ln.j): ln for ln in _unpack_links(made) if (ln.i, ln.j) in wanted})
    links += [new[ij] for ij in neighbours if ij in new]
    t_links = time.perf_counter() - t_links
    # The rest is serial (GTSAM holds the GIL all along): on a cluster it runs in a worker, which leaves the
    # driver's scheduler free to hand the idle core the work that later stages start ahead (pair surfaces).
    args = (str(dive.root), str(dive.products), ctx.cfg, pg, _pack_links(links), pair_files, len(ij))
    if ctx.client is None:
        res, reg, nav_how, warning, pg = _bundle_solve(*args)
    else:
        # the big arguments travel straight to a worker, not inside the task's graph
        big = {k: ctx.client.scatter([args[k]])[0] for k in (3, 4)}
        fut = ctx.client.submit(_bundle_solve, *[big.get(k, a) for k, a in enumerate(args)], pure=False,
                                priority=10)
        res, reg, nav_how, warning, pg = fut.result()
    if warning:
        ctx.log.warning("bundle_adjust: %s; keeping the navigation as priors from the pose-graph SLAM", warning)
    written = _write_nav(ctx, "slam", res.trajectory)
    out = {"outputs": written, "navigation": nav_how, "n_tracks": res.n_tracks, "n_observations": res.n_observations,
           "n_links": len(links),
           "error_initial": res.initial_error, "error_final": res.final_error, "iterations": res.iterations,
           "registration_error_median_m": float(np.median(reg)) if len(reg) else None,
           "timings_s": {"neighbour_links": t_links, **res.timings_s},
           "sigma_px": res.sigma_px, "sigma_pilot": res.sigma_pilot,
           "residual_sigma_px": res.residual_sigma_px if np.isfinite(res.residual_sigma_px) else None,
           "windows": res.windows}  # empty when solved whole (stereo.bundle.window_pairs)
    if res.sigma_pilot.get("reason"):
        ctx.log.warning("bundle_adjust: %s", res.sigma_pilot["reason"])
    out["summary"] = (f"{res.n_tracks} tracks, {res.n_observations} observations, stereo noise "
                      f"{res.sigma_px:.3g} px{' (from the pilot)' if res.sigma_pilot.get('sigma_px') else ''}, "
                      f"error {res.initial_error:.3g} -> {res.final_error:.3g}"
                      + (f" over {len(res.windows)} window solves" if res.windows else ""))
    return out


LOOP_CLOSURES_SETTINGS = NAV_GRAPH_SETTINGS + LOOP_SETTINGS + ["stereo.relative_pose"]
"""loop_closures re-solves the navigation graph with each round of closures, so it reads the navigation's settings."""

BUNDLE_SETTINGS = NAV_GRAPH_SETTINGS + ["stereo.bundle", "stereo.relative_pose", "stereo.features.max_width_px",
                                        "stereo.calibration.rectify_alpha"]
"""bundle_adjust: the navigation graph's factors, its own section, the neighbour links' relative poses and the
feature-scale rectification (stereo.pair.feature_rectification)."""

STAGES = [
    ("stereo_pairs", stereo_pairs, ["raw:*"], ["pairs"], PAIR_SETTINGS),
    # the pairs' stereo points give each pixel's range
    ("colour_model", colour_model, ["raw:*", "pairs"], ["colour_model"], COLOUR_MODEL_SETTINGS),
    # raw:*: both read the dive's navigation and calibration themselves
    ("loop_closures", loop_closures, ["raw:*", "pairs", "slam_initial.tum", "dead_reckoning.tum?"],
     ["loop_closures", "slam_pose_graph.tum", "pose_graph", "registration_errors", "visual_odometry"],
     LOOP_CLOSURES_SETTINGS),
    ("bundle_adjust", bundle_adjust, ["raw:*", "pairs", "slam_pose_graph.tum", "pose_graph", "loop_closures",
                                      "visual_odometry"],
     ["slam.tum"], BUNDLE_SETTINGS),
]
