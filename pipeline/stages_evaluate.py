"""The `evaluate` stage: on a simulated dive, every accuracy figure against `truth/`, for the report.

It reads whatever products exist (a run stopped with --to is evaluated as far as it went) and is re-made each run.
"""

from __future__ import annotations

import logging

import numpy as np

from core.atomic import atomic_write_text
from pipeline.stages import Stage

logger = logging.getLogger(__name__)

TRAJECTORIES = ["dead_reckoning", "slam_initial", "slam_pose_graph", "slam"]

# The acceptance figures of the issues (navigation #4, stereo #5, meshing #6) for a simulated dive:
# (figure key, comparison, bound, what the issue asks).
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


def _targets_table(figures: dict) -> tuple[str, dict]:
    import math

    rows, verdicts = [], {}
    for key, op, bound, what in TARGETS:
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


def _trajectory(products, stem: str):
    """The trajectory product with covariances (CSV) when the exporter wrote one, else the TUM file."""
    from pipeline.nav_export import read_trajectory

    tum = products / "nav" / f"{stem}.tum"
    return read_trajectory(tum) if tum.exists() else None


def evaluate(ctx) -> dict:
    import json

    dive = ctx.dive
    truth_dir = dive.truth_dir
    if truth_dir is None or not (truth_dir / "camera_poses.tum").exists():
        why = "no truth/ folder (a real dive): nothing to compare against"
        return {"not_made": {"evaluation/truth.json": why}, "summary": why}
    from navigation import metrics
    from core.trajectory import read_tum
    from pipeline import evaluate as ev
    from core.geo import LocalFrame

    truth = read_tum(truth_dir / "camera_poses.tum")
    figures: dict[str, float] = {}
    nav_table: dict[str, dict] = {}
    for stem in TRAJECTORIES:
        traj = _trajectory(dive.products, stem)
        if traj is None:
            continue
        try:
            nav_table[stem] = metrics.summary(traj, truth)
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

    lc_path = dive.products / "stereo" / "loop_closures.csv"
    if lc_path.exists():
        from core.formats.constraints import read_loop_closures_csv

        calib = dive.calibration
        alt = 2.0
        footprint = 2 * alt * np.tan(0.5 * 2 * np.arctan2(calib.image_size[1] / 2, calib.K_left[1, 1]))
        min_gap = getattr(getattr(ctx.cfg, "stereo", None), "loops", None)
        min_gap = getattr(min_gap, "min_index_gap", 10)
        figures.update(ev.loop_closure_truth(read_loop_closures_csv(lc_path), truth, footprint, min_gap))
    lc_report = dive.load_report("loop_closures") or {}
    reg = (lc_report.get("result") or {}).get("registration_error_median_m") or {}
    for k, v in reg.items():
        figures[f"loop-closure registration error median, {k} (m)"] = v

    model = dive.products / "meshing" / "model.ply"
    terrain = truth_dir / "terrain.ply"
    if terrain.exists() and (model.exists() or (dive.products / "ortho" / "bathymetry.tif").exists()):
        from navigation.metrics import match, umeyama_rigid

        # the truth's imaged grids were started ahead on a cluster (they need the truth alone): the parts take
        # them there, from the worker that holds them
        made_ahead = ctx.wait_prepared()
        grids = made_ahead[0] if made_ahead else _imaged_task(str(dive.root), str(dive.products))
        # The alignment of the trajectory that placed the model (the final one that exists).
        truth_T_est = None
        for stem in reversed(TRAJECTORIES):
            est = _trajectory(dive.products, stem)
            if est is not None:
                ie, it = match(est, truth)
                truth_T_est = umeyama_rigid(est.positions_xyz[ie], truth.positions_xyz[it])
                figures["model placed by"] = stem
                break
        frame = LocalFrame(dive.spec.origin.latitude_deg, dive.spec.origin.longitude_deg)
        # Independent parts, one task each (about 15, 8 and 5 s on the survey): two workers finish them together
        parts = [k for k, p in (("model", model), ("ortho", dive.products / "ortho" / "orthomosaic.tif"),
                                ("bathymetry", dive.products / "ortho" / "bathymetry.tif")) if p.exists()]
        for part in ctx.map(_evaluate_part, parts, str(terrain), str(dive.products), str(truth_dir), grids,
                            truth_T_est, frame, desc="evaluate", unit="part"):
            figures.update(part)

    atomic_write_text(dive.product("evaluation/truth.json"),
                      json.dumps({"figures": figures, "navigation": nav_table, "acceptance": _targets_table(figures)[1]},
                                 indent=2, default=float) + "\n")
    rows = "".join(f"<tr><td>{k}</td>" + "".join(f"<td class='num'>{v.get(c, float('nan')):.4g}</td>"
                                                  for c in ("ate_unaligned_m", "ate_aligned_m", "rpe_rms_m",
                                                            "inside_2sigma_share")) + "</tr>"
                   for k, v in nav_table.items())
    targets_html, verdicts = _targets_table(figures)
    atomic_write_text(dive.product("evaluation/navigation.html"),
                      targets_html + "<h3>Trajectories against the truth</h3>"
                      "<table><tr><th>solution</th><th>ATE unaligned (m)</th><th>ATE aligned (m)</th>"
                      "<th>RPE per 10 m (m)</th><th>inside 2 sigma</th></tr>" + rows + "</table>\n")
    summary = ", ".join(f"{k} {v:.3g}" for k, v in figures.items()
                        if k in ("slam ate_aligned_m", "mesh_error_median_m", "bathymetry_rmse_m"))
    n_fail = sum(v == "FAIL" for v in verdicts.values())
    n_pass = sum(v == "pass" for v in verdicts.values())
    return {"summary": f"against truth: {summary or 'no products to compare yet'}; "
                       f"{n_pass} acceptance figures pass, {n_fail} fail",
            "html": ["evaluation/navigation.html"], "metrics": figures, "acceptance": verdicts,
            "warnings": [f"acceptance figure not met: {k} = {figures.get(k)}" for k, v in verdicts.items()
                         if v == "FAIL"]}


def _imaged_task(root: str, products: str) -> dict:
    """The true terrain points on the 5 cm lattice that a true stereo pair sees ("imaged") or a true left image
    sees ("left_only"), and their median depth: the truth alone decides them."""
    from meshing.export import read_ply
    from core.trajectory import read_tum
    from pipeline import evaluate as ev
    from pipeline.dive import Dive

    dive = Dive(root, products)
    truth_dir = dive.truth_dir
    tv, tf, _ = read_ply(truth_dir / "terrain.ply")
    scene = ev.terrain_scene(ev._Mesh(tv, tf))
    lo, hi = tv.min(axis=0), tv.max(axis=0)
    imaged, left_only = ev.imaged_grids(read_tum(truth_dir / "camera_poses.tum"), dive.calibration, scene,
                                        (lo[0], hi[0], lo[1], hi[1]))
    return {"imaged": imaged, "left_only": left_only,
            "seafloor_depth_m": float(np.median(imaged[:, 2])) if len(imaged) else 0.0}


def prepare_evaluate(ctx) -> list:
    """On a simulated dive, start the imaged grids (about 10 s of one core on the survey) behind the ortho stage's
    tiles: they then take the cores that its serial assembly of the GeoTIFFs leaves idle. (Started after texture,
    this one long task halved lod's cores: a running task is not preempted by the higher priority of lod's.)"""
    truth_dir = ctx.dive.truth_dir
    if truth_dir is None or not (truth_dir / "terrain.ply").exists() or not (truth_dir / "camera_poses.tum").exists():
        return []
    return ctx.submit_map(_imaged_task, [str(ctx.dive.root)], str(ctx.dive.products))


def _evaluate_part(kind: str, terrain: str, products: str, truth_dir: str, grids: dict,
                   truth_T_est: np.ndarray | None, frame) -> dict:
    """The figures of the model ("model": error against the terrain, coverage), of the bathymetry or of the
    orthomosaic, each against the true terrain (grids: _imaged_task's)."""
    from pathlib import Path

    from meshing.export import read_ply
    from pipeline import evaluate as ev

    products_dir, truth = Path(products), Path(truth_dir)
    imaged, left_only = grids["imaged"], grids["left_only"]
    figures: dict = {}
    if kind == "ortho":
        if (truth / "texture_ortho.tif").exists():
            figures.update(ev.ortho_geometric_error(products_dir / "ortho" / "orthomosaic.tif",
                                                   truth / "texture_ortho.tif", frame, truth_T_est,
                                                   grids["seafloor_depth_m"]))
        return figures
    scene = ev.terrain_scene(ev._Mesh(*read_ply(terrain)[:2]))
    if kind == "model":
        v, f, _ = read_ply(products_dir / "meshing" / "model.ply")
        figures["mesh_error_unaligned_median_m"] = ev.mesh_error(v, scene, imaged)["mesh_error_median_m"]
        if truth_T_est is not None:
            v = v @ truth_T_est[:3, :3].T + truth_T_est[:3, 3]
        figures.update(ev.mesh_error(v, scene, imaged))
        # both coverage figures from one rasterisation of the model (15 M triangles on the survey preset) onto
        # the imaged points' lattice, in place of a raycasting scene that takes 15-30 s to build
        both = np.concatenate([imaged, left_only])
        z = ev.lattice_depths(v, f, both[:, 0], both[:, 1], ev.IMAGED_GRID_M)
        figures["coverage_share"] = ev.covered_share(z[:len(imaged)], imaged)
        figures["coverage_share_of_left_image_area"] = ev.covered_share(z[len(imaged):], left_only)
        return figures
    figures.update(ev.bathymetry_error(products_dir / "ortho" / "bathymetry.tif", frame, scene, imaged,
                                       truth_T_est=truth_T_est))
    return figures


STAGES = [Stage("evaluate", evaluate, [], ["evaluation"], (), True, prepare=prepare_evaluate,
               prepare_after="lod")]
