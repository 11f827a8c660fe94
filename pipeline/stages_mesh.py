"""Meshing stages: pair_meshes -> fuse -> texture -> lod -> ortho.

The algorithms are in meshing/; the products' paths come from the Dive by name. Per-pair and per-cell work goes
through `ctx.map` with top-level functions that take everything they need as arguments (picklable for Dask) and skip
items already on disk whose key (`item_key`: the item, the settings that change it, its input files) is unchanged.
Intermediate products (beside the contract's): `pairs_index` (per pair: stem, stamp, pose, bounds), per cell
(`Dive.cell_product`) its fused, cropped mesh, its vertex colours, its textured simplified mesh and atlas, and its
LOD level 1; `fused` (the cells stitched, uncoloured); the orthomosaic's tiles (`Dive.ortho_tile`).
"""

from __future__ import annotations

import json
import logging
import os
import time
from functools import lru_cache, partial
from pathlib import Path

import numpy as np

from core.atomic import atomic_open, atomic_path, atomic_write_text
from core.errors import StageError
from core.formats.geotiff import assembly_geotiff, copy_to_cog, write_window
from pipeline.pair_products import pair_skip_reason
from pipeline.stages import ItemFailure, Stage, forget_items, item_done, item_key, mark_item_done, peak_rss_mb

logger = logging.getLogger(__name__)

STAMP_TOL_S = 0.05

# The settings that the stages read (Stage.settings), by the meshing/ functions that read them, and those that
# change one item's product (its item_key). What an item's description already holds (a cell's size and margin,
# the fusion camera, the views chosen, the map grid, the tiles' rows and columns) is not repeated in its settings.
PAIR_SURFACE_SETTINGS = ["mesh.pair_*", "mesh.dense*"]
"""meshing.pair_mesh: a pair's cleaning, triangulation and (mesh.dense) SGBM points; they make its surface."""
CELL_PLAN_SETTINGS = ["mesh.cell_size_m", "mesh.cell_margin_m"]
"""meshing.cells.plan_cells: which cells there are, their bounds and their pairs."""
FUSE_CELL_SETTINGS = ["mesh.voxel_size_m", "mesh.sdf_trunc_m", "mesh.block_resolution", "mesh.fuse_image_scale",
                      "mesh.depth_max_m", "mesh.weight_threshold", "mesh.device"]
"""meshing.tsdf.fuse_cell and the fusion camera: one cell's fused mesh."""
VIEW_CHOICE_SETTINGS = ["mesh.view_nadir_weight", "mesh.view_centre_weight", "mesh.view_focus_weight",
                        "mesh.view_label_step", "mesh.blend_levels"]
"""meshing.texture.colour_surface: how the best view of a surface point is chosen and the views blended."""
TEXTURE_CELL_SETTINGS = ["mesh.texture_*", *VIEW_CHOICE_SETTINGS]
"""meshing.texture's colours and atlas of one cell (and mesh.lod_* for its LOD level 1, see _lod1_settings)."""

STAGE_SETTINGS = {
    "pair_meshes": [*PAIR_SURFACE_SETTINGS, "mesh.cell_size_m"],
    "fuse": [*CELL_PLAN_SETTINGS, *FUSE_CELL_SETTINGS],
    # mesh.voxel_size_m: the weld border of model.ply
    "texture": [*CELL_PLAN_SETTINGS, "mesh.texture_*", "mesh.view_*", "mesh.blend_levels", "mesh.lod_*",
                "mesh.crs_epsg", "mesh.voxel_size_m"],
    "lod": [*CELL_PLAN_SETTINGS, "mesh.lod_*"],
    # texture_image_scale and the view choice: mesh.ortho_source = "views" chooses and blends the views again
    "ortho": [*CELL_PLAN_SETTINGS, "mesh.ortho_*", "mesh.bathymetry_resolution_m", "mesh.crs_epsg",
              "mesh.texture_image_scale", *VIEW_CHOICE_SETTINGS],
}
"""The settings each meshing stage reads: they and nothing else make its fingerprint."""


def _write_bytes(path: Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def _surface_settings(ctx) -> dict:
    """The settings that change a pair's surface (and so its placed mesh): the SGBM ones only with mesh.dense."""
    return ctx.item_settings("mesh.pair_*", "mesh.dense*" if ctx.cfg.mesh.dense else "mesh.dense")


def _lod1_settings(ctx) -> dict:
    """The settings of a cell's LOD level 1, which texture makes for its atlas: those of every level but only
    level 1's face fraction (another level's fraction leaves it, and the cell's texture, as they are)."""
    s = ctx.item_settings("mesh.lod_*")
    fractions = s.pop("mesh.lod_face_fractions")
    return {**s, "mesh.lod_face_fractions[1]": fractions[1] if len(fractions) > 1 else None}


def _existing(p: Path) -> Path:
    """p, which an earlier stage made (a StageError naming it if not)."""
    if not p.exists():
        raise StageError(f"{p}: missing input product (run the stage that makes it, see `seafloor process --help`)")
    return p


def _right_name(left_stem: str) -> str:
    for a, b in (("LC16", "RC16"), ("_LC", "_RC"), ("left", "right"), ("LEFT", "RIGHT")):
        if a in left_stem:
            return left_stem.replace(a, b)
    return left_stem


def _find_image(folder: Path, stem: str) -> Path | None:
    for ext in (".tif", ".tiff", ".png", ".jpg"):
        p = folder / f"{stem}{ext}"
        if p.exists():
            return p
    return None


def _levels(dive):
    """The cameras' levels for an item, None where they are the containers' own (the item, and so its key, are then
    what they were before levels existed)."""
    from stereo.preprocess import Levels

    lv = dive.image_levels
    return None if lv == Levels() else lv


def _succeeded(items: list, results: list) -> tuple[list, list]:
    """The items and results of a map, less the items that failed (ItemFailure; the stage report lists them)."""
    ok = [k for k, r in enumerate(results) if not isinstance(r, ItemFailure)]
    return [items[k] for k in ok], [results[k] for k in ok]


def _cell_name(item: dict) -> str:
    return f"cell {item['name']}"


def _existing_cells(ctx, plan: list, kind: str, made_by: str) -> tuple[list, list[dict]]:
    """The cells of the plan whose product of `kind` (Dive.cell_product) exists, and a skip record for each of the
    others (a cell that failed in an earlier stage is left out of the later ones, not an error)."""
    keep, skipped = [], []
    for cell, members in plan:
        p = ctx.dive.cell_product(cell.name, kind)
        if p.exists():
            keep.append((cell, members))
        else:
            skipped.append({"item": f"cell {cell.name}", "reason": f"no {p.relative_to(ctx.dive.products)} "
                                                                   f"(failed in {made_by})"})
    for r in skipped:
        ctx.log.warning("%s: %s left out: %s", ctx.stage, r["item"], r["reason"])
    return keep, skipped


# --- pair_meshes ----------------------------------------------------------------------------------------------

# A pair's surface (Dive.surface: its pose-independent cleaned camera-frame points and triangles) is made ahead of
# pair_meshes on idle workers (its prepare step), and kept so that a new trajectory only re-places the meshes.

def _surface_items(dive, cfg, skipped: dict | None = None) -> list[dict]:
    """One item per usable pair product: what its surface depends on (and where it goes), none of it the pose.
    Pairs that stereo_pairs skipped go into `skipped` ({stem: reason}) instead."""
    npzs = sorted(dive.path("pairs", make_parent=False).glob("*.npz"))
    bayer, levels = dive.bayer, _levels(dive)
    items = []
    for p in npzs:
        why = pair_skip_reason(p)
        if why:
            if skipped is not None:
                skipped[p.stem] = f"no stereo points ({why})"
            continue
        left = dive.pair_image(p.stem) or _find_image(dive.image_dir, p.stem)
        item = {"npz": str(p), "stem": p.stem, "surface": str(dive.surface(p.stem)),
                "left": str(left) if left else None}
        if cfg.dense:
            right = dive.pair_image(p.stem, "right") or _find_image(dive.image_dir, _right_name(p.stem))
            item.update(right=str(right) if right else None, bayer=bayer,
                        **({"levels": levels} if levels else {}))
        items.append(item)
    return items


_SURFACE_KEYS = ("npz", "stem", "surface", "left", "right", "bayer", "levels")


def _surface(item: dict, cfg, calib, settings: dict) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """(points_cam_m, triangles, n_dense, made): a pair's surface, read from its product when that is fresh.
    settings: those that change it (_surface_settings)."""
    from meshing.pair_mesh import dense_points_sgbm, pair_surface

    out = Path(item["surface"])
    images = [item[k] for k in ("left", "right") if cfg.dense and item.get(k)]
    key = item_key({k: item.get(k) for k in _SURFACE_KEYS}, settings, inputs=[item["npz"]] + images)
    if item_done([out], key):
        try:
            with np.load(out) as z:
                return z["points_cam_m"], z["triangles"], int(z["n_dense"]), False
        except (OSError, KeyError, ValueError):
            pass  # unreadable (not ours): make it again
    with np.load(item["npz"]) as z:
        pts = np.asarray(z["points_cam_m"], float)
        uv = np.asarray(z["uv_left_px"], float)
    n_dense = 0
    if cfg.dense and item.get("left") and item.get("right"):
        from stereo.preprocess import load_raw_image, to_uint8

        left = to_uint8(load_raw_image(item["left"], item.get("bayer"), levels=item.get("levels")))
        right = to_uint8(load_raw_image(item["right"], None, levels=item.get("levels")))
        dp, duv = dense_points_sgbm(left, right, calib, cfg)
        n_dense = len(dp)
        pts, uv = np.concatenate([pts, dp]), np.concatenate([uv, duv])
    pts_cam, tri = pair_surface(pts, uv, cfg)
    with atomic_open(out, "wb") as f:
        np.savez(f, points_cam_m=pts_cam, triangles=tri, n_dense=n_dense)
    mark_item_done([out], key)
    return pts_cam, tri, n_dense, True


def _surface_item(item: dict, cfg, calib, settings: dict) -> bool:
    """pair_meshes' prepare task: make one pair's surface if it is not fresh; True when it was made."""
    return _surface(item, cfg, calib, settings)[3]


def prepare_pair_meshes(ctx) -> list:
    """Start every pair's surface on the cluster at low priority: they need the pair products only, so they fill
    the core that bundle_adjust's serial optimisation leaves idle. They wait for loop_closures: its serial work in
    the driver between rounds would lose half a core to them."""
    cfg = ctx.cfg.mesh
    items = _surface_items(ctx.dive, cfg)
    forget_items(ctx, [it["surface"] for it in items])
    return ctx.submit_map(_surface_item, items, cfg, ctx.dive.calibration if cfg.dense else None,
                          _surface_settings(ctx))


def _pair_mesh_item(item: dict, cfg, calib, settings: dict) -> dict:
    """One pair's mesh placed in the world: its surface (made with `settings`) at its pose."""
    from core.formats.ply import ply_bytes, read_ply
    from meshing.pair_mesh import PairMesh, place_pair_mesh

    out = Path(item["out"])
    T = np.asarray(item["world_T_cam"])
    images = [item[k] for k in ("left", "right") if cfg.dense and item.get(k)]
    key = item_key(item, settings, inputs=[item["npz"]] + images)
    if item_done([out], key):
        V, F, _ = read_ply(out)
        pm = PairMesh(V, F, T, item["stamp_s"])
        return {"stem": item["stem"], "n_triangles": len(F), "bounds_xy": pm.bounds_xy, "skipped": True,
                "cells": _cells_of(pm, cfg), "footprint_ne": _footprint(pm)}
    pts_cam, tri, n_dense, _ = _surface(item, cfg, calib, settings)
    pm = place_pair_mesh(pts_cam, tri, T, item["stamp_s"])
    with atomic_path(out) as tmp:
        tmp.write_bytes(ply_bytes(pm.vertices_world, pm.triangles))
    mark_item_done([out], key)
    return {"stem": item["stem"], "n_triangles": len(pm.triangles), "n_dense": n_dense, "bounds_xy": pm.bounds_xy,
            "skipped": False, "cells": _cells_of(pm, cfg), "footprint_ne": _footprint(pm)}


def _footprint(pm) -> list:
    """North/east convex hull (K, 2) of a pair mesh: the ground it imaged, for choosing texture views."""
    import cv2

    if len(pm.triangles) == 0:
        return []
    ne = pm.vertices_world[np.unique(pm.triangles), :2]
    hull = cv2.convexHull(ne.astype(np.float32)).reshape(-1, 2)
    return np.round(hull.astype(float), 3).tolist()


MIN_CELL_VERTICES = 20
"""A pair counts towards a cell only with at least this many vertices in it (corner slivers make empty cells)."""


def _cells_of(pm, cfg) -> list:
    if len(pm.triangles) == 0:
        return []
    ij = np.floor(pm.vertices_world[np.unique(pm.triangles), :2] / cfg.cell_size_m).astype(np.int64)
    cells, counts = np.unique(ij, axis=0, return_counts=True)
    return cells[counts >= MIN_CELL_VERTICES].tolist()


def pair_meshes(ctx) -> dict:
    """Per-pair Delaunay meshes placed by the SLAM trajectory (Dive.pair_mesh), and their index."""
    from core.trajectory import read_tum

    cfg = ctx.cfg.mesh
    dive = ctx.dive
    traj_path = dive.require("slam.tum")
    traj = read_tum(traj_path)
    skipped: dict[str, str] = {}
    base = _surface_items(dive, cfg, skipped)
    if not base:
        raise StageError(f"{dive.path('pairs', make_parent=False)}: no per-pair stereo points (run stereo_pairs "
                         "first)")
    stamps = []
    for it in base:
        with np.load(it["npz"]) as z:
            if "stamp_s" not in z:
                raise StageError(f"{it['npz']}: no stamp_s key (expected the stereo_pairs npz layout)")
            stamps.append(float(z["stamp_s"]))
    rows = traj.rows_at(stamps, STAMP_TOL_S)
    calib = dive.calibration if cfg.dense else None
    # The colour model's attenuation is fitted on DVL altitudes: each view is corrected at its own
    altitudes = dive.nav.dvl.altitude_at(np.asarray(stamps))
    items, unmatched = [], 0
    for it, t, r, alt in zip(base, stamps, rows, altitudes):
        if r < 0:
            unmatched += 1
            continue
        items.append({**it, "stamp_s": t, "world_T_cam": traj.world_T_x[r].tolist(),
                      "out": str(dive.pair_mesh(it["stem"])),
                      "altitude_m": float(alt) if np.isfinite(alt) else None})
    if unmatched:
        ctx.log.warning("pair_meshes: %d of %d pairs have no pose in %s within %.2f s; skipped", unmatched,
                        len(base), traj_path, STAMP_TOL_S)
    n_ahead = len(ctx.wait_prepared())
    if ctx.prepared is None:  # nothing made ahead (serial run): --force redoes the surfaces here
        forget_items(ctx, [it["surface"] for it in items])
    t0 = time.perf_counter()
    forget_items(ctx, [it["out"] for it in items])
    results = ctx.map(_pair_mesh_item, items, cfg, calib, _surface_settings(ctx), desc="pair meshes", unit="pair",
                      name=lambda it: f"pair {it['stem']}")
    items, results = _succeeded(items, results)
    index = [{"stem": it["stem"], "stamp_s": it["stamp_s"], "world_T_cam": it["world_T_cam"],
              "bounds_xy": list(r["bounds_xy"]), "n_triangles": r["n_triangles"], "cells": r["cells"],
              "cell_size_m": cfg.cell_size_m, "left_image": it.get("left"),
              "altitude_m": it["altitude_m"], "footprint_ne": r["footprint_ne"]}
             for it, r in zip(items, results)]
    atomic_write_text(dive.path("pairs_index"), json.dumps(index))
    wall = time.perf_counter() - t0
    n_tri = int(sum(r["n_triangles"] for r in results))
    ctx.log.info("pair_meshes: %d pairs -> %d triangles in %.1f s", len(items), n_tri, wall)
    return {"summary": f"{len(items)} pairs -> {n_tri} triangles ({len(skipped)} pairs without stereo points)",
            "n_pairs": len(items), "n_unmatched": unmatched, "n_triangles": n_tri, "n_skipped": len(skipped),
            "skipped": [{"item": f"pair {k}", "reason": why} for k, why in skipped.items()],
            "n_skipped_existing": int(sum(r["skipped"] for r in results)),
            "n_empty": int(sum(r["n_triangles"] == 0 for r in results)),
            "n_surfaces_made_ahead": n_ahead, "s_per_pair": wall / max(1, len(items))}


# --- fuse -----------------------------------------------------------------------------------------------------

def _load_index(dive) -> list[dict]:
    p = dive.require("pairs_index")
    return json.loads(p.read_text())


def _fuse_cell_item(item: dict, K: np.ndarray, image_size: tuple[int, int], cfg, settings: dict) -> dict:
    """One cell's fused mesh, cropped to its core; `settings`: those that change it (FUSE_CELL_SETTINGS)."""
    from meshing.cells import Cell
    from core.formats.ply import ply_bytes, read_ply
    from meshing.pair_mesh import PairMesh
    from meshing.tsdf import fuse_cell

    out = Path(item["out"])
    cell = Cell(**item["cell"])
    key = item_key(item, K, image_size, settings, inputs=item["plys"])
    if item_done([out], key):
        V, F, _ = read_ply(out)
        return {"cell": cell.name, "n_vertices": len(V), "n_triangles": len(F), "skipped": True,
                "peak_rss_mb": peak_rss_mb()}
    meshes = []
    for ply, T in zip(item["plys"], item["poses"]):
        V, F, _ = read_ply(ply)
        meshes.append(PairMesh(V, F, np.asarray(T)))
    V, F = fuse_cell(cell, meshes, K, image_size, cfg)
    with atomic_path(out) as tmp:
        tmp.write_bytes(ply_bytes(V, F))
    mark_item_done([out], key)
    return {"cell": cell.name, "n_vertices": len(V), "n_triangles": len(F), "skipped": False,
            "peak_rss_mb": peak_rss_mb()}


def _cell_plan(dive, cfg) -> tuple[list[dict], list]:
    from meshing.cells import plan_cells

    index = _load_index(dive)
    if any(r.get("cell_size_m") != cfg.cell_size_m for r in index):
        raise StageError(f"{dive.path('pairs_index', make_parent=False)} was made for another mesh.cell_size_m; "
                         "rerun pair_meshes")
    plan = plan_cells([tuple(r["bounds_xy"]) for r in index], cfg, [np.asarray(r["cells"]) for r in index])
    return index, plan


def textured_cells(dive, cfg) -> list[tuple[int, Path]]:
    """The coloured mesh of each textured cell (the parts that model.ply joins), with its place in the cell plan."""
    _, plan = _cell_plan(dive, cfg)
    cells = [(k, dive.cell_product(cell.name, "colour")) for k, (cell, _) in enumerate(plan)]
    return [(k, p) for k, p in cells if p.exists()]


def fuse(ctx) -> dict:
    """TSDF fusion in cells (Dive.cell_product(cell, "mesh")), stitched into the fused mesh."""
    from dataclasses import asdict

    from meshing.cells import Cell
    from core.formats.ply import StreamingPlyWriter, read_ply
    from meshing.tsdf import fusion_camera

    cfg = ctx.cfg.mesh
    dive = ctx.dive
    index, plan = _cell_plan(dive, cfg)

    K_fuse, size_fuse = fusion_camera(dive.calibration, cfg.fuse_image_scale)
    items = []
    for cell, members in plan:
        items.append({"name": cell.name, "cell": asdict(cell),
                      "out": str(dive.cell_product(cell.name, "mesh")),
                      "plys": [str(dive.pair_mesh(index[k]["stem"])) for k in members],
                      "poses": [index[k]["world_T_cam"] for k in members]})
    t0 = time.perf_counter()
    forget_items(ctx, [it["out"] for it in items])
    # Cells are stitched into one welded PLY in their order as they come (memory: one cell, whatever the dive's
    # size), here while the cluster fuses the rest: after the last cell, most of the stitching is done
    results = []
    with atomic_path(dive.path("fused")) as tmp:
        with StreamingPlyWriter(tmp, colours=False, border_m=max(0.05, 4 * cfg.voxel_size_m)) as w:
            for it, r in zip(items, ctx.imap(_fuse_cell_item, items, K_fuse, size_fuse, cfg,
                                             ctx.item_settings(*FUSE_CELL_SETTINGS), desc="fuse cells",
                                             unit="cell", name=_cell_name)):
                if isinstance(r, ItemFailure):
                    Path(it["out"]).unlink(missing_ok=True)  # later stages leave the cell out
                    continue
                results.append(r)
                V, F, _ = read_ply(it["out"])
                w.add(V, F, None, Cell(**it["cell"]).core_bounds)
    wall = time.perf_counter() - t0
    n_vertices, n_triangles = w.n_vertices, w.n_faces
    empty = [r["cell"] for r in results if r["n_triangles"] == 0]
    if empty:
        ctx.log.warning("fuse: %d cells came out empty: %s", len(empty), ", ".join(empty[:10]))
    ctx.log.info("fuse: %d pair meshes in %d cells -> %d vertices, %d triangles in %.1f s", len(index), len(items),
                 n_vertices, n_triangles, wall)
    return {"summary": f"{len(index)} pair meshes in {len(items)} cells -> {n_vertices} vertices",
            "n_pairs": len(index), "n_cells": len(items), "n_empty_cells": len(empty), "n_vertices": n_vertices,
            "n_triangles": n_triangles, "s_per_pair": wall / max(1, len(index)),
            "peak_rss_mb_cells": max([r["peak_rss_mb"] for r in results] + [0.0])}


# --- texture --------------------------------------------------------------------------------------------------

@lru_cache(maxsize=4)
def _colour_model(path: str, mtime_ns: int):
    from stereo.preprocess import ColourModel

    return ColourModel.load(path)


def _load_view_image(path: str, bayer: str | None, size: tuple[int, int], colour_model: str | None,
                     altitude_m: float | None, levels=None, pair_product: str | None = None) -> np.ndarray:
    """A view's colour-corrected RGB image, uint8, at `size` (w, h), read at the camera's levels; a range-aware
    colour model takes each pixel's range from the pair's stereo points (`pair_product`)."""
    import cv2

    from stereo.preprocess import load_raw_image

    # as read (uint16) when the colour model corrects it: its multiply scales to [0, 1] at the same time
    img = load_raw_image(path, bayer, as_float=not colour_model, levels=levels)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if colour_model:
        model = _colour_model(colour_model, os.stat(colour_model).st_mtime_ns)
        ranges = None
        if model.kind == "range" and pair_product:
            from pipeline.pair_products import pair_range_grid

            ranges = pair_range_grid(pair_product, (img.shape[1], img.shape[0]), model.grid_shape)
        img = model.apply(img, altitude_m, ranges)
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.convertScaleAbs(img, alpha=255.0)


def _cell_views(dive, cfg, index: list[dict], members: list[int]) -> list[dict]:
    cal = dive.calibration.scaled(cfg.texture_image_scale)
    bayer, levels = dive.bayer, _levels(dive)
    cm = dive.path("colour_model", make_parent=False)
    out = []
    for k in members:
        r = index[k]
        path = r.get("left_image") or str(dive.pair_image(r["stem"]) or _find_image(dive.image_dir, r["stem"]) or "")
        if not path:
            continue
        out.append({"path": path, "bayer": bayer, "size": list(cal.image_size), "K": cal.K_left.tolist(),
                    "dist": cal.dist_left.tolist(), "world_T_cam": r["world_T_cam"],
                    "colour_model": str(cm) if cm.exists() else None, "altitude_m": r.get("altitude_m"),
                    "pair_product": str(dive.pair_product(r["stem"])),
                    **({"levels": levels} if levels else {})})
    return out


def _view_files(view_specs: list[dict]) -> list[str]:
    """The files that views read, for an item's key: their images and the colour model that corrects them."""
    models = sorted({v["colour_model"] for v in view_specs if v.get("colour_model")})
    # the stereo points give a range-aware colour model each pixel's range
    products = [v["pair_product"] for v in view_specs if v.get("colour_model") and v.get("pair_product")]
    return [v["path"] for v in view_specs] + models + [p for p in products if os.path.exists(p)]


def _make_views(view_specs: list[dict], altitude_m: float | None):
    """Views of the specs; each is colour-corrected at its own DVL altitude, else at altitude_m."""
    from meshing.texture import View, image_sharpness, normalise_sharpness

    views = []
    for v in view_specs:
        alt = v.get("altitude_m") if v.get("altitude_m") is not None else altitude_m
        loader = partial(_load_view_image, v["path"], v["bayer"], tuple(v["size"]), v["colour_model"], alt,
                         v.get("levels"), v.get("pair_product"))
        view = View(np.asarray(v["K"]), np.asarray(v["dist"]), np.asarray(v["world_T_cam"]), tuple(v["size"]),
                    loader=loader)
        # Measured on the image that the cell loads anyway, not once per image in pair_meshes: most images serve
        # more than one cell, but loading each there cost that stage more (docs/meshing.md)
        view.sharpness = image_sharpness(view.pixels())
        views.append(view)
    normalise_sharpness(views)
    return views


def _texture_cell_item(item: dict, cfg, settings: dict) -> dict:
    """One cell's vertex colours, LOD level 1 and textured atlas; `settings`: those that change them."""
    import cv2

    from core.formats.ply import ply_bytes, read_ply
    from meshing.lod import level_target, simplify
    from meshing.raycast import make_scene
    from meshing.texture import texture_mesh, vertex_colours, vertex_normals

    col_out, tex_out, png_out = Path(item["colour_out"]), Path(item["tex_out"]), Path(item["png_out"])
    lod1_out = Path(item["lod1_out"])
    outs = [col_out, tex_out, png_out, lod1_out]
    key = item_key(item, settings, inputs=[item["ply"]] + _view_files(item["views"]))
    if item_done(outs, key):
        return {"cell": item["name"], "skipped": True, "peak_rss_mb": peak_rss_mb()}
    V, F, _ = read_ply(item["ply"])
    if len(F) == 0:
        with atomic_path(col_out) as tmp:
            tmp.write_bytes(ply_bytes(V, F, np.zeros((len(V), 3), np.uint8)))
        with atomic_path(tex_out) as tmp:
            np.savez(tmp, vertices=np.zeros((0, 3)), triangles=np.zeros((0, 3), np.int32), uv=np.zeros((0, 2)),
                     valid_bits=np.zeros(0, np.uint8))
        with atomic_path(png_out) as tmp:
            cv2.imwrite(str(tmp), np.zeros((1, 1, 3), np.uint8))
        with atomic_path(lod1_out) as tmp:
            tmp.write_bytes(ply_bytes(V, F, np.zeros((len(V), 3), np.uint8)))
        mark_item_done(outs, key)
        return {"cell": item["name"], "skipped": False, "n_views": 0, "peak_rss_mb": peak_rss_mb()}
    poses = np.array([v["world_T_cam"] for v in item["views"]]) if item["views"] else np.zeros((0, 4, 4))
    altitude = float(np.median(V[:, 2]) - np.median(poses[:, 2, 3])) if len(poses) else None
    views = _make_views(item["views"], altitude)
    scene = make_scene(V, F)
    colours = vertex_colours(V, vertex_normals(V, F), views, cfg, scene)
    with atomic_path(col_out) as tmp:
        tmp.write_bytes(ply_bytes(V, F, colours))
    # The atlas mesh is LOD level 1, coloured, which the lod stage takes over instead of simplifying again
    if len(cfg.lod_face_fractions) > 1:
        Vs, Fs, Cs = simplify(V, F, level_target(len(F), 1, cfg), colours, cfg.lod_simplifier)
    else:
        Vs, Fs, Cs = V, F, colours
    with atomic_path(lod1_out) as tmp:
        tmp.write_bytes(ply_bytes(Vs, Fs, Cs))
    tm = texture_mesh(Vs, Fs, views, cfg, scene)
    with atomic_path(tex_out) as tmp:
        # valid_bits: which atlas texels a view saw (np.packbits, atlas shape from the PNG); the ortho reads it
        np.savez(tmp, vertices=tm.vertices, triangles=tm.triangles, uv=tm.uv, valid_bits=np.packbits(tm.valid))
    with atomic_path(png_out) as tmp:
        cv2.imwrite(str(tmp), tm.atlas[..., ::-1])
    mark_item_done(outs, key)
    return {"cell": item["name"], "skipped": False, "n_views": len(views), "atlas_px": int(tm.atlas.shape[0]),
            "peak_rss_mb": peak_rss_mb()}


def _model_export_item(kind: str, parts: list[dict], paths: dict[str, str], frame, georef, border_m: float) -> dict:
    """One of the textured model's exports from the cells: "ply" (model.ply, NED with vertex colours, welded at the
    cell borders) or "obj_glb" (model.obj, its .mtl and atlases beside it, and model.glb, in the CRS).
    paths: the products' paths by name (model.ply, model.obj, model.mtl, model.glb)."""
    from core.formats.mesh_files import StreamingGlbWriter, StreamingObjWriter, TexturedPart, ned_to_crs
    from core.formats.ply import StreamingPlyWriter, read_ply

    if kind == "ply":
        with atomic_path(Path(paths["model.ply"])) as tmp:
            with StreamingPlyWriter(tmp, colours=True, border_m=border_m) as w:
                for part in parts:
                    V, F, C = read_ply(part["colour"])
                    w.add(V, F, C, tuple(part["core"]))
        return {"n_vertices": w.n_vertices, "n_triangles": w.n_faces}
    # OBJ and GLB cell by cell: only one cell's textured mesh is in memory at a time
    obj_path = Path(paths["model.obj"])
    with atomic_path(obj_path) as obj_tmp, atomic_path(Path(paths["model.glb"])) as glb_tmp, \
            StreamingObjWriter(obj_tmp, "model") as obj, StreamingGlbWriter(glb_tmp) as glb:
        for p in parts:
            with np.load(p["tex"]) as z:
                if len(z["triangles"]) == 0:
                    continue
                part = TexturedPart(ned_to_crs(z["vertices"], frame, georef), z["triangles"], z["uv"],
                                    Path(p["png"]).read_bytes(), p["name"])
            _write_bytes(obj_path.with_name(obj.add(part)), part.atlas_png)  # the OBJ names its atlases
            glb.add(part)
        atomic_write_text(Path(paths["model.mtl"]), obj.mtl_text)
    return {}


def texture(ctx) -> dict:
    """Vertex colours and atlases per cell; model.ply (NED, colours), model.obj/.mtl/png, model.glb."""
    from core.formats.mesh_files import make_georef, prj_text, sidecar_json
    from meshing.texture import select_views

    cfg = ctx.cfg.mesh
    dive = ctx.dive
    index, plan = _cell_plan(dive, cfg)
    plan, skipped = _existing_cells(ctx, plan, "mesh", "fuse")
    items = []
    for cell, members in plan:
        x0, y0, x1, y1 = cell.core_bounds
        if "footprint_ne" in index[0]:
            pick = select_views([index[k]["footprint_ne"] for k in members],
                                np.array([np.array(index[k]["world_T_cam"])[:2, 3] for k in members]),
                                (x0 - 0.1, y0 - 0.1, x1 + 0.1, y1 + 0.1), cfg.view_max_candidates)
            members = [members[k] for k in pick]
        else:  # an index from before footprints: the views nearest the cell centre
            centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            members = sorted(members, key=lambda k: float(np.hypot(*(np.array(index[k]["world_T_cam"])[:2, 3]
                                                                      - centre))))
            members = sorted(members[: cfg.view_max_candidates])
        items.append({"name": cell.name, "ply": str(_existing(dive.cell_product(cell.name, "mesh"))),
                      "colour_out": str(dive.cell_product(cell.name, "colour")),
                      "tex_out": str(dive.cell_product(cell.name, "texture")),
                      "png_out": str(dive.cell_product(cell.name, "atlas")),
                      "lod1_out": str(dive.cell_product(cell.name, "lod1")),
                      "views": _cell_views(dive, cfg, index, members)})
    t0 = time.perf_counter()
    forget_items(ctx, [it["colour_out"] for it in items])
    settings = {**ctx.item_settings(*TEXTURE_CELL_SETTINGS), **_lod1_settings(ctx)}
    # a cell's cost grows with its mesh (texels, vertices, ray casts) and its views
    results = ctx.map(_texture_cell_item, items, cfg, settings, desc="texture cells", unit="cell",
                      costs=[os.path.getsize(it["ply"]) * (1 + len(it["views"])) for it in items], name=_cell_name)
    for it, r in zip(items, results):
        if isinstance(r, ItemFailure):  # later stages leave the cell out
            Path(it["colour_out"]).unlink(missing_ok=True)
    plan = [pc for pc, r in zip(plan, results) if not isinstance(r, ItemFailure)]
    items, results = _succeeded(items, results)
    wall = time.perf_counter() - t0
    frame = dive.local_frame
    georef = make_georef(frame, cfg.crs_epsg)
    # The two exports are independent: one worker stitches model.ply while the other writes the OBJ and the GLB
    parts = [{"colour": it["colour_out"], "tex": it["tex_out"], "png": it["png_out"], "name": it["name"],
              "core": list(cell.core_bounds)} for it, (cell, _) in zip(items, plan)]
    paths = {name: str(dive.path(name)) for name in ("model.ply", "model.obj", "model.mtl", "model.glb")}
    made = ctx.map(_model_export_item, ["ply", "obj_glb"], parts, paths, frame, georef,
                   max(0.05, 4 * cfg.voxel_size_m), desc="model files", unit="file")
    n_vertices, n_triangles = made[0]["n_vertices"], made[0]["n_triangles"]
    atomic_write_text(dive.path("model.crs.json"), sidecar_json(georef, frame))
    atomic_write_text(dive.path("model.prj"), prj_text(georef.epsg))
    ctx.log.info("texture: %d cells, %d vertices -> model.ply/obj/glb (EPSG:%d) in %.1f s", len(items), n_vertices,
                 georef.epsg, wall)
    return {"summary": f"{len(items)} cells textured -> model.ply/obj/glb (EPSG:{georef.epsg})",
            "n_cells": len(items), "n_vertices": n_vertices, "n_triangles": n_triangles, "epsg": georef.epsg,
            "n_skipped": len(skipped), "skipped": skipped,
            "s_per_pair": wall / max(1, len(index)),
            "peak_rss_mb_cells": max([r["peak_rss_mb"] for r in results] + [0.0])}


# --- lod ------------------------------------------------------------------------------------------------------

def _lod_cell_item(item: dict, cfg, settings: dict) -> dict:
    """One cell's levels of detail as GLB tiles; `settings`: those that change them (mesh.lod_*)."""
    from core.formats.ply import read_ply
    from core.formats.tiles3d import bounding_box, glb_tile
    from meshing.lod import build_levels

    outs = [Path(p) for p in item["outs"]]
    info_out = Path(str(outs[0]) + ".json")  # the levels' errors and sizes, for the tileset of a resumed run
    lod1 = item.get("lod1")
    key = item_key(item, settings, inputs=[item["ply"]] + ([lod1] if lod1 else []))
    if item_done(outs + [info_out], key):
        return json.loads(info_out.read_text())
    V, F, C = read_ply(item["ply"])
    if len(F) == 0:
        return {"name": item["name"], "levels": []}
    known = {1: read_ply(lod1)} if lod1 and len(cfg.lod_face_fractions) > 1 else None
    levels = build_levels(V, F, C, cfg, known)
    info = []
    for lev, out in zip(levels, outs):
        with atomic_path(out) as tmp:
            tmp.write_bytes(glb_tile(lev["vertices"], lev["triangles"], lev["colours"]))
        info.append({"uri": out.name, "geometric_error_m": lev["geometric_error_m"],
                     "n_triangles": len(lev["triangles"])})
    result = {"name": item["name"], "box": bounding_box(V), "levels": info}
    atomic_write_text(info_out, json.dumps(result, default=float))
    mark_item_done(outs + [info_out], key)
    return result


def lod(ctx) -> dict:
    """Simplified levels per cell as GLB tiles (Dive.tile) and a 3D Tiles tileset.json."""
    from core.formats.tiles3d import tileset

    cfg = ctx.cfg.mesh
    dive = ctx.dive
    _, plan = _cell_plan(dive, cfg)
    plan, skipped = _existing_cells(ctx, plan, "colour", "fuse or texture")
    items = []
    for cell, _ in plan:
        ply = dive.cell_product(cell.name, "colour")
        lod1 = dive.cell_product(cell.name, "lod1")
        items.append({"name": cell.name, "ply": str(ply), "lod1": str(lod1) if lod1.exists() else None,
                      "outs": [str(dive.tile(cell.name, k)) for k in range(len(cfg.lod_face_fractions))]})
    forget_items(ctx, [it["outs"][0] for it in items])
    results = ctx.map(_lod_cell_item, items, cfg, ctx.item_settings("mesh.lod_*"), desc="lod cells", unit="cell",
                      name=_cell_name)
    cells = [r for r in _succeeded(items, results)[1] if r["levels"]]
    o = dive.spec.origin
    ts = tileset(cells, o.latitude_deg, o.longitude_deg)
    atomic_write_text(dive.path("tileset"), json.dumps(ts, indent=1))
    n_tiles = sum(len(r["levels"]) for r in cells)
    ctx.log.info("lod: %d cells -> %d tiles", len(cells), n_tiles)
    return {"summary": f"{len(cells)} cells -> {n_tiles} tiles", "n_cells": len(cells), "n_tiles": n_tiles,
            "n_skipped": len(skipped), "skipped": skipped,
            "geometric_error_m_per_level": [float(np.max([r["levels"][k]["geometric_error_m"] for r in cells]))
                                            for k in range(len(cfg.lod_face_fractions))] if cells else []}


# --- ortho ----------------------------------------------------------------------------------------------------

def _cells_near(cell_plys: list[tuple[tuple[float, float, float, float], str]], bounds, margin: float) -> list[str]:
    x0, y0, x1, y1 = bounds
    return [p for (b, p) in cell_plys if b[0] <= x1 + margin and x0 - margin <= b[2] and b[1] <= y1 + margin
            and y0 - margin <= b[3]]


def _atlas_part(a: dict):
    import cv2

    from meshing.ortho import AtlasPart

    with np.load(a["tex"]) as z:
        V, F, uv, bits = z["vertices"], z["triangles"], z["uv"], z["valid_bits"]
    atlas = cv2.imread(a["png"], cv2.IMREAD_COLOR)[..., ::-1]
    valid = np.unpackbits(bits, count=atlas.shape[0] * atlas.shape[1]).reshape(atlas.shape[:2]).astype(bool)
    return AtlasPart(V, F, uv, atlas, valid, tuple(a["core"]))


def _ortho_tile_item(item: dict, grid, frame, cfg, settings: dict) -> dict:
    """One tile of the orthomosaic and the bathymetry; `settings`: those that change it beyond the grid's."""
    from meshing.cells import stitch
    from core.formats.ply import read_ply
    from meshing.ortho import bathymetry_tile, ortho_tile, ortho_tile_from_atlases
    from meshing.raycast import make_scene

    out = Path(item["out"])
    atlas_files = [f for a in item["atlases"] for f in (a["tex"], a["png"])]
    key = item_key(item, grid, frame, settings, inputs=item["cells"] + _view_files(item["views"]) + atlas_files)
    if item_done([out], key):
        return {"out": str(out), "skipped": True, "peak_rss_mb": peak_rss_mb()}
    parts = [read_ply(p)[:2] for p in item["cells"]]
    V, F, _ = stitch(parts)
    rs, cs = slice(*item["rows"]), slice(*item["cols"])
    if len(F) == 0:
        rgb = np.zeros((rs.stop - rs.start, cs.stop - cs.start, 3), np.float32)
        valid = np.zeros(rgb.shape[:2], bool)
        bathy = None
    else:
        scene = make_scene(V, F)
        z_top = float(V[:, 2].min() - 1.0)
        if cfg.ortho_source == "atlas":
            rgb, valid = ortho_tile_from_atlases(grid, frame, rs, cs, [_atlas_part(a) for a in item["atlases"]],
                                                 z_top)
        else:
            views = _make_views(item["views"], None) if item["views"] else []
            rgb, valid = ortho_tile(grid, frame, rs, cs, scene, z_top, views, cfg)
        bathy = None
        if item.get("bathy"):
            bgrid = item["bathy"]["grid"]
            pair_scenes = []
            for ply in item["bathy"]["pair_plys"]:
                pv, pf, _ = read_ply(ply)
                if len(pf):
                    pair_scenes.append((make_scene(pv, pf), (*pv[:, :2].min(axis=0), *pv[:, :2].max(axis=0))))
            bathy = bathymetry_tile(bgrid, frame, slice(*item["bathy"]["rows"]), slice(*item["bathy"]["cols"]),
                                    scene, z_top, pair_scenes)
    with atomic_path(out) as tmp:
        kw = {}
        if bathy is not None:
            kw = {"depth": bathy[0], "uncertainty": bathy[1], "count": bathy[2]}
        with open(tmp, "wb") as f:
            np.savez(f, rgb=np.clip(rgb, 0, 255).round().astype(np.uint8), valid=valid, **kw)
    mark_item_done([out], key)
    return {"out": str(out), "skipped": False, "peak_rss_mb": peak_rss_mb()}


def ortho(ctx) -> dict:
    """Orthomosaic (RGB COG) and bathymetry (depth, uncertainty, count), each tile by tile (Dive.ortho_tile)."""
    from core.formats.ply import read_ply
    from meshing.cells import overlapping, overlaps
    from meshing.ortho import MapGrid, make_grid, tiles

    cfg = ctx.cfg.mesh
    dive = ctx.dive
    frame = dive.local_frame
    if cfg.ortho_source not in ("atlas", "views"):
        raise StageError(f"mesh.ortho_source = {cfg.ortho_source!r}: expected 'atlas' or 'views'")
    index, plan = _cell_plan(dive, cfg)
    plan, skipped = _existing_cells(ctx, plan, "colour" if cfg.ortho_source == "atlas" else "mesh",
                                    "fuse or texture")
    cell_plys, lo, hi = [], np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    cell_atlases = []
    for cell, _ in plan:
        p = _existing(dive.cell_product(cell.name, "mesh"))
        V, F, _ = read_ply(p)
        if len(F) == 0:
            continue
        b = (*V[:, :2].min(0), *V[:, :2].max(0))
        lo, hi = np.minimum(lo, b[:2]), np.maximum(hi, b[2:])
        cell_plys.append((tuple(float(v) for v in b), str(p)))
        if cfg.ortho_source == "atlas":
            cell_atlases.append({"tex": str(_existing(dive.cell_product(cell.name, "texture"))),
                                 "png": str(_existing(dive.cell_product(cell.name, "atlas"))),
                                 "core": [float(v) for v in cell.core_bounds]})
    if not cell_plys:
        raise StageError("ortho: the fused model is empty (see the fuse report)")
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    grid = make_grid(bounds, cfg.ortho_resolution_m, frame, cfg.crs_epsg)
    ratio = max(1, int(round(cfg.bathymetry_resolution_m / cfg.ortho_resolution_m)))
    tile = max(ratio, (cfg.ortho_tile_px // ratio) * ratio)
    bgrid = MapGrid(grid.x0, grid.y0, grid.resolution_m * ratio, -(-grid.width // ratio), -(-grid.height // ratio),
                    grid.epsg)
    # Tiles chosen and blended from the views need a margin for the blending pyramid; atlas lookups do not
    margin_px = 2 ** cfg.blend_levels * 2 if cfg.ortho_source == "views" else 0
    pair_bounds = np.asarray([r["bounds_xy"] for r in index], float).reshape(-1, 4)
    items = []
    for k, (rows, cols, inner_r, inner_c) in enumerate(tiles(grid, tile, margin_px)):
        rr = np.array([rows.start, rows.start, rows.stop - 1, rows.stop - 1])
        cc = np.array([cols.start, cols.stop - 1, cols.start, cols.stop - 1])
        n, e = grid.local_ne(frame, rr, cc)
        tb = (float(n.min()), float(e.min()), float(n.max()), float(e.max()))
        near = _cells_near(cell_plys, tb, 0.3)
        members = overlapping(pair_bounds, tb)
        r0, c0 = rows.start + inner_r.start, cols.start + inner_c.start
        br = (r0 // ratio, -(-(rows.start + inner_r.stop) // ratio))
        bc = (c0 // ratio, -(-(cols.start + inner_c.stop) // ratio))
        atlases = [a for a in cell_atlases if overlaps(a["core"], tb)]
        items.append({"out": str(dive.ortho_tile(k)), "cells": near,
                      "rows": (rows.start, rows.stop), "cols": (cols.start, cols.stop),
                      "inner": ((inner_r.start, inner_r.stop), (inner_c.start, inner_c.stop)),
                      "views": _cell_views(dive, cfg, index, members) if cfg.ortho_source == "views" else [],
                      "atlases": atlases,
                      "bathy": {"grid": bgrid, "rows": br, "cols": bc,
                                "pair_plys": [str(dive.pair_mesh(index[j]["stem"])) for j in members]}})
    t0 = time.perf_counter()
    forget_items(ctx, [it["out"] for it in items])
    settings = ctx.item_settings("mesh.ortho_source",
                                 *(VIEW_CHOICE_SETTINGS if cfg.ortho_source == "views" else []))
    # a tile's cost is mostly its pair meshes' ray casts (bathymetry) and its cells' atlases or views
    results = ctx.map(_ortho_tile_item, items, grid, frame, cfg, settings, desc="ortho tiles", unit="tile",
                      costs=[1 + len(it["bathy"]["pair_plys"]) + len(it["atlases"]) + len(it["views"])
                             for it in items], name=lambda it: f"tile {Path(it['out']).stem}")
    items, results = _succeeded(items, results)  # a failed tile stays transparent in the maps
    wall = time.perf_counter() - t0
    # Assemble tile by tile into tiled GTiffs (bounded memory), then copy to COGs. The assembly files are temporary
    # and left uncompressed; the COG copy compresses on every core (the same bytes as one thread, less serial work)
    tmp_rgb = dive.path("orthomosaic_assembly")
    tmp_bat = dive.path("bathymetry_assembly")
    n_valid = 0
    with assembly_geotiff(tmp_rgb, width=grid.width, height=grid.height, count=4, dtype="uint8", epsg=grid.epsg,
                          transform=grid.transform, descriptions=["red", "green", "blue", "alpha"]) as dst_rgb, \
            assembly_geotiff(tmp_bat, width=bgrid.width, height=bgrid.height, count=3, dtype="float32",
                             epsg=grid.epsg, transform=bgrid.transform, nodata=np.nan,
                             descriptions=["depth_m", "uncertainty_m", "count"]) as dst_bat:
        for it in items:
            with np.load(it["out"]) as z:
                (ir0, ir1), (ic0, ic1) = it["inner"]
                rgb = z["rgb"][ir0:ir1, ic0:ic1]
                valid = z["valid"][ir0:ir1, ic0:ic1]
                n_valid += int(valid.sum())
                bands = np.concatenate([rgb.transpose(2, 0, 1), (valid[None] * 255).astype(np.uint8)])
                write_window(dst_rgb, bands, it["cols"][0] + ic0, it["rows"][0] + ir0)
                if "depth" in z:
                    br0, bc0 = it["bathy"]["rows"][0], it["bathy"]["cols"][0]
                    b = np.stack([z["depth"], z["uncertainty"], z["count"].astype(np.float32)]).astype(np.float32)
                    write_window(dst_bat, b, bc0, br0)
    copy_to_cog(tmp_rgb, dive.path("orthomosaic"))
    copy_to_cog(tmp_bat, dive.path("bathymetry"))
    tmp_rgb.unlink()
    tmp_bat.unlink()
    ctx.log.info("ortho: %dx%d px at %.3f m (EPSG:%d), %d tiles in %.1f s", grid.width, grid.height,
                 grid.resolution_m, grid.epsg, len(items), wall)
    return {"summary": f"{grid.width}x{grid.height} px at {grid.resolution_m:.3f} m, EPSG:{grid.epsg}",
            "width_px": grid.width, "height_px": grid.height, "resolution_m": grid.resolution_m, "epsg": grid.epsg,
            "coverage": n_valid / max(1, grid.width * grid.height), "n_tiles": len(items),
            "n_skipped": len(skipped), "skipped": skipped,
            "s_per_pair": wall / max(1, len(index)),
            "peak_rss_mb_tiles": max([r["peak_rss_mb"] for r in results] + [0.0])}


STAGES = [
    # raw:* where a stage reads raw inputs itself (images, DVL altitudes, calibration, dive.yaml's levels and origin)
    Stage("pair_meshes", pair_meshes, ["raw:*", "slam.tum", "pairs"], ["pair_meshes", "pairs_index", "surfaces"],
          STAGE_SETTINGS["pair_meshes"],
          prepare=prepare_pair_meshes, prepare_inputs=["pairs"], prepare_after="loop_closures"),
    ("fuse", fuse, ["pairs_index", "pair_meshes"], ["fused"], STAGE_SETTINGS["fuse"]),
    # the pairs' stereo points give a range-aware colour model each pixel's range
    ("texture", texture, ["raw:*", "fused", "pairs_index", "colour_model", "pairs"],
     ["model.ply", "model.obj", "model.mtl", "model.glb", "model.crs.json", "model.prj"], STAGE_SETTINGS["texture"]),
    ("lod", lod, ["model.ply"], ["tileset"], STAGE_SETTINGS["lod"]),
    # the pair meshes for the bathymetry's spread, the colour model for mesh.ortho_source = "views"
    ("ortho", ortho, ["raw:*", "fused", "pairs_index", "pair_meshes", "model.glb", "colour_model", "pairs"],
     ["orthomosaic", "bathymetry"], STAGE_SETTINGS["ortho"]),
]
