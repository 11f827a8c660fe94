"""The `evaluate` stage: on a simulated dive, every accuracy figure against `truth/`, for the report.

It reads whatever products exist (a run stopped with --to is evaluated as far as it went) and is re-made each run.
It is the only stage that reads `truth/`: besides the figures (evaluation/truth.json, evaluation/navigation.html) it
draws the trajectories against the truth (evaluation/nav/), which the report shows in its section.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from core.atomic import atomic_write_text
from core.errors import SeafloorError
from pipeline.dive import TRAJECTORIES
from pipeline.stages import Stage
from pipeline.stages_mesh import CELL_PLAN_SETTINGS

logger = logging.getLogger(__name__)

TRUTH_FILES = {"poses": "camera_poses.tum", "terrain": "terrain.ply", "texture": "texture_ortho.tif",
               "habitat": "habitat.tif", "image_classes": "image_classes.csv"}
"""The simulator's truth/ files that evaluate reads: the left camera's true world_T_cam at image times (TUM), the
true terrain mesh and its albedo orthomosaic, the habitat raster and each left image's true habitat class."""

OUTPUTS = ["evaluation", "evaluation_nav_html", "evaluation_nav"]

# The acceptance figures of navigation, stereo and meshing for a simulated dive:
# (figure key, comparison, bound, what is asked).
TARGETS = [
    ("slam_pose_graph ate_aligned_m", "<", 0.02, "pose-graph SLAM aligned ATE under 2 cm"),
    ("slam_pose_graph aligned ATE / dead reckoning's", "<=", 0.2, "pose-graph SLAM at most 1/5 of DR's ATE"),
    ("slam ate_aligned_m", "<", 0.006, "refined trajectory aligned ATE under 6 mm"),
    ("closures_correct_share", ">=", 0.99, "accepted loop closures at least 99% correct (5 cm, 1 deg)"),
    ("crossover_poses_covered_share", ">=", 0.8, "closures cover at least 80% of the true crossovers"),
    ("loop-closure registration error median, slam_pose_graph (m)", "<", 0.02,
     "loop-closure feature registration error median under 2 cm"),
    ("mesh_error_median_m", "<", 0.01, "model vs true terrain: median under 1 cm"),
    ("mesh_error_p95_m", "<", 0.03, "model vs true terrain: 95th percentile under 3 cm"),
    ("coverage_share", ">=", 0.95, "at least 95% of the imaged area covered"),
    ("bathymetry_rmse_m", "<", 0.02, "bathymetry RMSE under 2 cm"),
    ("ortho_error_median_px", "<", 2.0, "orthomosaic geometric error under 2 px"),
]

HABITAT_TARGETS = [
    ("habitat_accuracy_unlabelled", ">=", 0.9, "habitat class of the unlabelled images at least 90% right"),
    ("habitat_cluster_ari", ">=", 0.6, "K-means clusters against the true habitats: adjusted Rand index >= 0.6"),
]
"""The habitat figures, acceptance figures only for a dive the habitat stage classified from labels (on a dive
without labels the clusters' index is reported, not judged)."""


def _targets_table(figures: dict, targets: list = TARGETS) -> tuple[str, dict]:
    import math

    rows, verdicts = [], {}
    for key, op, bound, what in targets:
        v = figures.get(key)
        if v is None or (isinstance(v, float) and math.isnan(v)):
            verdict = "not measured"
        else:
            ok = {"<": v < bound, "<=": v <= bound, ">=": v >= bound}[op]
            verdict = "pass" if ok else "FAIL"
        verdicts[key] = verdict
        shown = "" if v is None else f"{v:.4g}"
        colour = {"pass": "#1e8449", "FAIL": "#c0392b"}.get(verdict, "#7f8c8d")
        rows.append(f"<tr><td>{what}</td><td class='num'>{shown}</td><td>{op} {bound:g}</td>"
                    f"<td style='color:{colour};font-weight:bold'>{verdict}</td></tr>")
    html = ("<h3>Acceptance figures</h3><table><tr><th>figure</th><th>value</th><th>target</th><th></th></tr>"
            + "".join(rows) + "</table>")
    return html, verdicts


def _truth(dive, kind: str) -> Path | None:
    """The truth/ file of `kind` (TRUTH_FILES), None when the dive has none (a real dive)."""
    truth_dir = dive.truth_dir
    p = truth_dir / TRUTH_FILES[kind] if truth_dir is not None else None
    return p if p is not None and p.exists() else None


def _trajectory(dive, stem: str):
    """The trajectory product `stem` (its TUM file, with the covariances of the CSV beside it), None if not made."""
    from pipeline.nav_export import read_trajectory

    tum = dive.trajectory(stem)
    return read_trajectory(tum) if tum.exists() else None


def _navigation_figures(dive, truth_path: Path) -> list[str]:
    """The trajectories against the truth, as the report draws them against each other (pipeline.nav_compare):
    tracks, position error, 2-sigma uncertainty, innovations and loop-closure registration errors."""
    from pipeline.nav_compare import compare_dive

    try:
        made = compare_dive(dive, dive.path("evaluation_nav"), truth_path)
    except Exception as e:  # noqa: BLE001 - a failed figure must not cost the figures
        logger.warning("evaluate: navigation figures failed: %s", e)
        return []
    if made is None:
        return []
    _, res = made
    return [str(Path(f).resolve().relative_to(dive.products.resolve())) for f in res["figures"]]


def evaluate(ctx) -> dict:
    import json

    dive = ctx.dive
    truth_poses = _truth(dive, "poses")
    if truth_poses is None:
        why = "no truth/ folder (a real dive): nothing to compare against"
        return {"not_made": {name: why for name in OUTPUTS}, "summary": why}
    from core.trajectory import read_tum
    from navigation import metrics
    from pipeline import evaluate as ev

    truth = read_tum(truth_poses)
    figures: dict[str, float] = {}
    nav_table: dict[str, dict] = {}
    for stem in TRAJECTORIES:
        traj = _trajectory(dive, stem)
        if traj is None:
            continue
        try:
            nav_table[stem] = metrics.summary(traj, truth, ctx.settings["nav.rpe_distance_m"],
                                             ctx.settings["nav.crossover_radius_m"])
        except Exception as e:  # noqa: BLE001 - one bad product must not hide the others' figures
            logger.warning("evaluate: %s: %s", stem, e)
            continue
        for k in ("ate_unaligned_m", "ate_aligned_m", "inside_2sigma_share"):
            if k in nav_table[stem]:
                figures[f"{stem} {k}"] = nav_table[stem][k]
    if "dead_reckoning" in nav_table:
        dr = nav_table["dead_reckoning"]["ate_aligned_m"]
        for stem in ("slam_initial", "slam_pose_graph", "slam"):
            if stem in nav_table and dr > 0:
                figures[f"{stem} aligned ATE / dead reckoning's"] = nav_table[stem]["ate_aligned_m"] / dr

    lc_path = dive.path("loop_closures", make_parent=False)
    if lc_path.exists():
        from core.formats.constraints import read_loop_closures_csv

        calib = dive.calibration
        alt = 2.0
        footprint = 2 * alt * np.tan(0.5 * 2 * np.arctan2(calib.image_size[1] / 2, calib.K_left[1, 1]))
        min_gap = ctx.settings["stereo.loops.min_index_gap"]
        figures.update(ev.loop_closure_truth(read_loop_closures_csv(lc_path), truth, footprint, min_gap))
    lc_report = dive.load_report("loop_closures") or {}
    reg = (lc_report.get("result") or {}).get("registration_error_median_m") or {}
    for k, v in reg.items():
        figures[f"loop-closure registration error median, {k} (m)"] = v

    products = {"model": dive.path("model.ply", make_parent=False),
                "ortho": dive.path("orthomosaic", make_parent=False),
                "bathymetry": dive.path("bathymetry", make_parent=False)}
    terrain = _truth(dive, "terrain")
    if terrain is not None and (products["model"].exists() or products["bathymetry"].exists()):
        # the truth's imaged grids were started ahead on a cluster (they need the truth alone): the parts take
        # them there, from the worker that holds them
        made_ahead = ctx.wait_prepared()
        grids = made_ahead[0] if made_ahead else _imaged_task(str(dive.root), str(dive.products))
        # The alignment of the trajectory that placed the model (the final one that exists).
        truth_T_est = None
        for stem in reversed(TRAJECTORIES):
            est = _trajectory(dive, stem)
            if est is not None:
                ie, it = metrics.match(est, truth)
                truth_T_est = metrics.umeyama_rigid(est.positions_xyz[ie], truth.positions_xyz[it])
                figures["model placed by"] = stem
                break
        # Independent parts, one task each: two workers finish them together. The model goes in groups of its
        # cells, whose figures are joined here: no process holds the whole model.
        parts: list = [k for k in ("ortho", "bathymetry") if products[k].exists()]
        if products["model"].exists():
            try:
                groups, share = _model_groups(ctx)
                parts += [{"cells": g, "share": share} for g in groups]
            except SeafloorError as e:  # the other figures still count
                logger.warning("evaluate: no model figures: %s", e)
        model_parts = []
        for part, got in zip(parts, ctx.map(_evaluate_part, parts, products, str(terrain), _truth(dive, "texture"),
                                             grids, truth_T_est, dive.local_frame, truth.positions_xyz[:, :2],
                                             desc="evaluate", unit="part")):
            (model_parts.append if isinstance(part, dict) else figures.update)(got)
        if model_parts:
            figures.update(ev.model_figures(model_parts))

    habitat = _habitat_figures(dive)
    figures.update(habitat)
    targets = TARGETS + (HABITAT_TARGETS if "habitat_accuracy_unlabelled" in habitat else [])
    nav_figures = _navigation_figures(dive, truth_poses)
    atomic_write_text(dive.path("evaluation"),
                      json.dumps({"figures": figures, "navigation": nav_table,
                                  "acceptance": _targets_table(figures, targets)[1]},
                                 indent=2, default=float) + "\n")
    rows = "".join(f"<tr><td>{k}</td>" + "".join(f"<td class='num'>{v.get(c, float('nan')):.4g}</td>"
                                                  for c in ("ate_unaligned_m", "ate_aligned_m", "rpe_rms_m",
                                                            "inside_2sigma_share")) + "</tr>"
                   for k, v in nav_table.items())
    targets_html, verdicts = _targets_table(figures, targets)
    atomic_write_text(dive.path("evaluation_nav_html"),
                      targets_html + "<h3>Trajectories against the truth</h3>"
                      "<table><tr><th>solution</th><th>ATE unaligned (m)</th><th>ATE aligned (m)</th>"
                      "<th>RPE per 10 m (m)</th><th>inside 2 sigma</th></tr>" + rows + "</table>\n")
    summary = ", ".join(f"{k} {v:.3g}" for k, v in figures.items()
                        if k in ("slam ate_aligned_m", "mesh_error_median_m", "bathymetry_rmse_m"))
    n_fail = sum(v == "FAIL" for v in verdicts.values())
    n_pass = sum(v == "pass" for v in verdicts.values())
    not_made = {} if nav_figures else {"evaluation_nav": "no trajectory to draw against the truth"}
    return {"summary": f"against truth: {summary or 'no products to compare yet'}; "
                       f"{n_pass} acceptance figures pass, {n_fail} fail",
            "html": [dive.layout["evaluation_nav_html"]], "figures": nav_figures, "metrics": figures,
            "acceptance": verdicts, "not_made": not_made,
            "warnings": [f"acceptance figure not met: {k} = {figures.get(k)}" for k, v in verdicts.items()
                         if v == "FAIL"]}


def _habitat_figures(dive) -> dict:
    """The habitat stage's classes, clusters and class map against truth/ (image_classes.csv, habitat.tif), when it
    made them: {} otherwise."""
    import csv

    from pipeline import evaluate as ev

    labels = dive.path("habitat_labels", make_parent=False)
    truth_csv = _truth(dive, "image_classes")
    if not labels.exists() or truth_csv is None:
        return {}
    try:
        with open(truth_csv, encoding="utf-8", newline="") as f:
            truth_rows = list(csv.DictReader(f))
        truth = {Path(r["image"]).stem: r["class"] for r in truth_rows}
        names_by_index = {int(r["class_index"]): r["class"] for r in truth_rows if r.get("class_index", "") != ""}
        with open(labels, encoding="utf-8", newline="") as f:
            rows = list(csv.DictReader(f))
        stem = {r["image"]: Path(r["image"]).stem for r in rows}
        figures = ev.habitat_image_truth({stem[r["image"]]: r["class"] for r in rows},
                                         {stem[r["image"]]: int(r["cluster"]) for r in rows if r["cluster"] != ""},
                                         {stem[r["image"]] for r in rows if r["labelled"]}, truth)
        class_map, habitat_tif = dive.path("class_map", make_parent=False), _truth(dive, "habitat")
        if class_map.exists() and habitat_tif is not None and "habitat_accuracy_unlabelled" in figures:
            from core.formats.geotiff import class_names_of, read_geotiff

            names = class_names_of(read_geotiff(habitat_tif).tags)
            if not names:  # the truth raster's tag missing: the simulator's class order
                from simulation.terrain import HABITATS

                names = [names_by_index.get(k, n) for k, n in enumerate(HABITATS)]
            figures.update(ev.class_map_agreement(class_map, habitat_tif, names))
        return figures
    except (OSError, KeyError, ValueError) as e:  # a bad product must not cost the other figures
        logger.warning("evaluate: habitat figures failed: %s", e)
        return {}


def _imaged_task(root: str, products: str) -> dict:
    """The true terrain points on the 5 cm lattice that a true stereo pair sees ("imaged") or a true left image
    sees ("left_only"), and their median depth: the truth alone decides them."""
    from core.formats.ply import read_ply
    from core.trajectory import read_tum
    from pipeline import evaluate as ev
    from pipeline.dive import Dive

    dive = Dive(root, products)
    tv, tf, _ = read_ply(_truth(dive, "terrain"))
    scene = ev.terrain_scene(ev.Mesh(tv, tf))
    lo, hi = tv.min(axis=0), tv.max(axis=0)
    imaged, left_only = ev.imaged_grids(read_tum(_truth(dive, "poses")), dive.calibration, scene,
                                        (lo[0], hi[0], lo[1], hi[1]))
    return {"imaged": imaged, "left_only": left_only,
            "seafloor_depth_m": float(np.median(imaged[:, 2])) if len(imaged) else 0.0}


def prepare_evaluate(ctx) -> list:
    """On a simulated dive, start the imaged grids (one long task of one core) behind the ortho stage's tiles: they
    then take the cores that its serial assembly of the GeoTIFFs leaves idle. (Started after texture, this one long
    task halved lod's cores: a running task is not preempted by the higher priority of lod's.)"""
    if _truth(ctx.dive, "terrain") is None or _truth(ctx.dive, "poses") is None:
        return []
    return ctx.submit_map(_imaged_task, [str(ctx.dive.root)], str(ctx.dive.products))


MODEL_SAMPLE_VERTICES = 1_000_000
"""mesh_error's sample of the model's vertices: a survey model has 8 M, a whole dive's over 100 M; the sample's
median and 95th percentile are within about 0.1 % of the whole's."""

MODEL_GROUP_VERTICES = 3_000_000
"""The model's cells go to evaluate's tasks in groups of about this many vertices (one task's memory and time)."""


def _model_groups(ctx) -> tuple[list[list[tuple[int, str]]], float]:
    """The textured cells (those that model.ply joins) in groups of consecutive cells for _evaluate_part, and the
    share of their vertices that mesh_error's sample takes."""
    from core.formats.ply import ply_counts
    from pipeline.stages_mesh import textured_cells

    cells = textured_cells(ctx.dive, ctx.cfg.mesh)
    sizes = [ply_counts(p)[0] for _, p in cells]
    share = min(1.0, MODEL_SAMPLE_VERTICES / max(1, sum(sizes)))
    groups: list[list[tuple[int, str]]] = []
    n = MODEL_GROUP_VERTICES
    for (k, p), size in zip(cells, sizes):
        if n + size > MODEL_GROUP_VERTICES and (not groups or groups[-1]):
            groups.append([])
            n = 0
        groups[-1].append((k, str(p)))
        n += size
    return groups, share


def _evaluate_part(part, products: dict[str, Path], terrain: str, truth_texture: Path | None, grids: dict,
                   truth_T_est: np.ndarray | None, frame, camera_ne: np.ndarray | None = None) -> dict:
    """The figures of the bathymetry or of the orthomosaic (its placement, and its colours against the true
    albedo), or a group of the model's cells' part of its figures (error against the terrain, coverage, colours;
    ev.model_part_figures), each against the truth (part: "ortho", "bathymetry" or {"cells": [(k, path), ...],
    "share": mesh_error's sample share}; products: the paths of the three, by kind; grids: _imaged_task's;
    camera_ne: the true cameras' north/east)."""
    from core.formats.ply import read_ply
    from pipeline import evaluate as ev

    imaged, left_only = grids["imaged"], grids["left_only"]
    if isinstance(part, dict):
        return ev.model_part_figures(part["cells"], terrain, imaged, left_only, truth_T_est, truth_texture, frame,
                                     part["share"])
    figures: dict = {}
    if part == "ortho":
        if truth_texture is not None:
            figures.update(ev.ortho_geometric_error(products["ortho"], truth_texture, frame, truth_T_est,
                                                   grids["seafloor_depth_m"]))
            if camera_ne is not None:
                try:
                    figures.update(ev.ortho_colour_error(products["ortho"], truth_texture, frame, camera_ne,
                                                         truth_T_est, grids["seafloor_depth_m"]))
                except (ValueError, np.linalg.LinAlgError) as e:  # the colour figures must not cost the others
                    logger.warning("evaluate: ortho colour figures failed: %s", e)
        return figures
    scene = ev.terrain_scene(ev.Mesh(*read_ply(terrain)[:2]))
    figures.update(ev.bathymetry_error(products["bathymetry"], frame, scene, imaged,
                                       truth_T_est=truth_T_est))
    return figures


STAGES = [Stage("evaluate", evaluate, [], OUTPUTS,
                ["stereo.loops.min_index_gap", "nav.rpe_distance_m", "nav.crossover_radius_m", *CELL_PLAN_SETTINGS],
                True, prepare=prepare_evaluate,
               prepare_after="lod")]
