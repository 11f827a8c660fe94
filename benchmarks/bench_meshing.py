"""Meshing benchmark: time per pair at 1360x1024 for per-pair meshing (sparse and SGBM dense), fusion, texturing and
ortho; accuracy against the synthetic truth; peak RSS of fusion + texturing per cell for two dive sizes; and the
before/after blending images for docs/img/. Prints figures, asserts nothing.

    nice python benchmarks/bench_meshing.py            # the full run (docs/performance.md says how long)
    nice python benchmarks/bench_meshing.py --quick    # smaller dive, no memory runs
    nice python benchmarks/bench_meshing.py --steep [--cells DIR/meshing/cells/*.lod1.ply]   # steep cells
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _spec(north_m: float, east_m: float):
    from meshing.synthetic import SyntheticSpec

    return SyntheticSpec(north_m=north_m, east_m=east_m, image_size=(1360, 1024), focal_px=1770.0,
                         points_per_pair=3000, seed=5)


def timings(north_m: float, east_m: float, img_dir: Path | None) -> dict:
    import cv2
    import open3d as o3d

    from meshing.cells import occupied_cells, plan_cells, stitch
    from meshing.config import MeshConfig
    from meshing.ortho import make_grid, ortho_tile
    from meshing.pair_mesh import build_pair_mesh, dense_points_sgbm
    from meshing.raycast import make_scene
    from meshing.synthetic import make_synthetic_dive
    from meshing.texture import View, image_sharpness, normalise_sharpness, texture_mesh, vertex_colours, vertex_normals
    from meshing.tsdf import fuse_cell, fusion_camera
    from core.geo import LocalFrame

    out: dict = {}
    cfg = MeshConfig()
    t = time.perf_counter()
    syn = make_synthetic_dive(_spec(north_m, east_m))
    n = len(syn.pairs)
    out["n_pairs"] = n
    out["synthetic_s"] = time.perf_counter() - t
    truth = make_scene(syn.terrain_vertices, syn.terrain_triangles)

    def dist(p):
        return truth.compute_distance(o3d.core.Tensor(np.asarray(p, np.float32))).numpy()

    # Per-pair meshing: sparse (3000 points) and sparse + SGBM dense (at 680x512)
    t = time.perf_counter()
    pms = [build_pair_mesh(p["points_cam_m"], p["uv_left_px"], syn.world_T_cam[i], cfg, p["stamp_s"])
           for i, p in enumerate(syn.pairs)]
    out["pair_mesh_sparse_s_per_pair"] = (time.perf_counter() - t) / n
    c = np.concatenate([m.vertices_world[m.triangles].mean(1) for m in pms])
    dc = dist(c)
    out["pair_mesh_sparse_face_err_median_m"], out["pair_mesh_sparse_face_err_p95_m"] = np.median(dc), np.percentile(dc, 95)
    k_dense = list(range(0, n, max(1, n // 6)))[:6]
    t_dense, derr = 0.0, []
    for i in k_dense:
        left, right = syn.render_left(i), syn.render_right(i)
        t = time.perf_counter()
        p = syn.pairs[i]
        dp, duv = dense_points_sgbm(left, right, syn.calib, cfg)
        m = build_pair_mesh(np.concatenate([p["points_cam_m"], dp]), np.concatenate([p["uv_left_px"], duv]),
                            syn.world_T_cam[i], cfg)
        t_dense += time.perf_counter() - t
        derr.append(dist(m.vertices_world[m.triangles].mean(1)))
    de = np.concatenate(derr)
    out["pair_mesh_dense_s_per_pair"] = t_dense / len(k_dense)
    out["pair_mesh_dense_face_err_median_m"], out["pair_mesh_dense_face_err_p95_m"] = np.median(de), np.percentile(de, 95)

    # Fusion in cells
    K, size = fusion_camera(syn.calib, cfg.fuse_image_scale)
    plan = plan_cells([m.bounds_xy for m in pms], cfg, [occupied_cells(m.vertices_world, cfg.cell_size_m) for m in pms])
    t = time.perf_counter()
    parts = [fuse_cell(cell, [pms[k] for k in mem], K, size, cfg) for cell, mem in plan]
    out["fuse_s_per_pair"] = (time.perf_counter() - t) / n
    V, F, _ = stitch(parts)
    out["n_cells"], out["n_vertices"] = len(plan), len(V)
    d = dist(V)
    out["fused_err_median_m"], out["fused_err_p95_m"] = np.median(d), np.percentile(d, 95)

    # Texturing (vertex colours + atlas of the 20 % level) from 680x512 views
    s = cfg.texture_image_scale
    cal = syn.calib.scaled(s)
    t = time.perf_counter()
    views = [View(cal.K_left, cal.dist_left, syn.world_T_cam[i], cal.image_size, image=syn.render_left(i, s))
             for i in range(n)]
    out["render_views_s"] = time.perf_counter() - t
    for v in views:
        v.sharpness = image_sharpness(v.image)
    normalise_sharpness(views)
    scene = make_scene(V, F)
    from meshing.cells import crop_to_core
    from meshing.lod import simplify

    t = time.perf_counter()
    for (cell, mem), (cv, cf) in zip(plan, parts):
        if len(cf) == 0:
            continue
        vv = [views[k] for k in mem][: cfg.view_max_candidates]
        vertex_colours(cv, vertex_normals(cv, cf), vv, cfg, scene)
        sv, sf, _ = simplify(cv, cf, max(cfg.lod_min_faces, int(len(cf) * cfg.lod_face_fractions[1])))
        texture_mesh(sv, sf, vv, cfg, scene)
    out["texture_s_per_pair"] = (time.perf_counter() - t) / n

    # Orthomosaic at 5 mm, hard seams and multi-band
    frame = LocalFrame(-33.84, 151.26)
    lo, hi = V[:, :2].min(0) + 0.05, V[:, :2].max(0) - 0.05
    grid = make_grid((lo[0], lo[1], hi[0], hi[1]), cfg.ortho_resolution_m, frame)
    z_top = float(V[:, 2].min() - 1)
    res = {}
    for levels in (1, cfg.blend_levels):
        t = time.perf_counter()
        rgb, valid = ortho_tile(grid, frame, slice(0, grid.height), slice(0, grid.width), scene, z_top, views, cfg,
                                blend_levels=levels)
        res[levels] = (rgb, valid, time.perf_counter() - t)
    out["ortho_s_per_pair"] = res[cfg.blend_levels][2] / n
    out["ortho_px"] = [grid.width, grid.height]
    rr, cc = np.mgrid[0:grid.height, 0:grid.width]
    nn, ee = grid.local_ne(frame, rr, cc)
    tex = syn.texture_at(nn, ee)
    err = _match_px(res[cfg.blend_levels][0], tex)
    out["ortho_err_median_px"], out["ortho_err_p95_px"], out["ortho_matches"] = np.median(err), np.percentile(err, 95), len(err)
    zt = syn.height(nn, ee)
    from meshing.raycast import cast_down

    zb, _ = cast_down(scene, nn[::10, ::10], ee[::10, ::10], z_top)
    ok = np.isfinite(zb)
    out["bathymetry_rmse_m"] = float(np.sqrt(np.mean((zb[ok] - zt[::10, ::10][ok]) ** 2)))
    if img_dir is not None:
        blend_demo(img_dir)
    return out


def blend_demo(img_dir: Path) -> None:
    """docs/img/blend_before.png / blend_after.png: the orthomosaic of a calm-textured synthetic survey whose views
    differ by +-30 % in gain (plus vignetting), with hard seams and with multi-band blending."""
    import cv2

    from meshing.cells import occupied_cells, plan_cells, stitch
    from meshing.config import MeshConfig
    from meshing.ortho import make_grid, ortho_tile
    from meshing.pair_mesh import build_pair_mesh
    from meshing.raycast import make_scene
    from meshing.synthetic import SyntheticSpec, make_synthetic_dive
    from meshing.texture import View
    from meshing.tsdf import fuse_cell, fusion_camera
    from core.geo import LocalFrame

    cfg = MeshConfig()
    syn = make_synthetic_dive(SyntheticSpec(north_m=2.4, east_m=1.6, image_size=(680, 512), focal_px=885.0,
                                            texture_contrast=0.3, gain_spread=0.3, seed=11))
    pms = [build_pair_mesh(p["points_cam_m"], p["uv_left_px"], syn.world_T_cam[i], cfg) for i, p in enumerate(syn.pairs)]
    K, size = fusion_camera(syn.calib, 0.5)
    plan = plan_cells([m.bounds_xy for m in pms], cfg, [occupied_cells(m.vertices_world, cfg.cell_size_m) for m in pms])
    V, F, _ = stitch([fuse_cell(c, [pms[k] for k in mem], K, size, cfg) for c, mem in plan])
    scene = make_scene(V, F)
    views = [View(syn.calib.K_left, syn.calib.dist_left, syn.world_T_cam[i], syn.calib.image_size,
                  image=syn.render_left(i)) for i in range(len(pms))]
    frame = LocalFrame(-33.84, 151.26)
    grid = make_grid((0.3, 0.2, 2.1, 1.4), 0.004, frame)
    img_dir.mkdir(parents=True, exist_ok=True)
    for name, levels in (("blend_before.png", 1), ("blend_after.png", cfg.blend_levels)):
        rgb, _ = ortho_tile(grid, frame, slice(0, grid.height), slice(0, grid.width), scene, float(V[:, 2].min() - 1),
                            views, cfg, blend_levels=levels)
        cv2.imwrite(str(img_dir / name), np.clip(rgb, 0, 255).astype(np.uint8)[..., ::-1])


def _match_px(a, b) -> np.ndarray:
    import cv2

    g1 = cv2.cvtColor(np.clip(a, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(np.clip(b, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.7 * n.distance]
    return np.linalg.norm(np.array([k1[m.queryIdx].pt for m in good]) - np.array([k2[m.trainIdx].pt for m in good]),
                          axis=1)


def memory_run(north_m: float, east_m: float, q) -> None:
    """Fusion + texturing cell by cell in a fresh process (spawn); reports its peak RSS and the largest cell."""
    from meshing.cells import occupied_cells, plan_cells
    from meshing.config import MeshConfig
    from meshing.lod import simplify
    from meshing.pair_mesh import build_pair_mesh
    from meshing.raycast import make_scene
    from meshing.synthetic import make_synthetic_dive
    from meshing.texture import View, texture_mesh, vertex_colours, vertex_normals
    from meshing.tsdf import fuse_cell, fusion_camera

    cfg = MeshConfig()
    syn = make_synthetic_dive(_spec(north_m, east_m))
    pms = [build_pair_mesh(p["points_cam_m"], p["uv_left_px"], syn.world_T_cam[i], cfg) for i, p in enumerate(syn.pairs)]
    # What the dive itself holds (pair meshes, synthetic truth) before any cell work, then the most during it
    import threading

    import psutil

    proc = psutil.Process()
    base_mb = proc.memory_info().rss / 2**20
    peak = {"mb": base_mb}
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak["mb"] = max(peak["mb"], proc.memory_info().rss / 2**20)
            time.sleep(0.02)

    threading.Thread(target=sample, daemon=True).start()
    K, size = fusion_camera(syn.calib, cfg.fuse_image_scale)
    plan = plan_cells([m.bounds_xy for m in pms], cfg, [occupied_cells(m.vertices_world, cfg.cell_size_m) for m in pms])
    cal = syn.calib.scaled(cfg.texture_image_scale)
    for cell, mem in plan:
        V, F = fuse_cell(cell, [pms[k] for k in mem], K, size, cfg)
        if len(F) == 0:
            continue
        # Views are loaded lazily (one image in memory at a time), as in the texture stage
        vv = [View(cal.K_left, cal.dist_left, syn.world_T_cam[k], cal.image_size,
                   loader=lambda k=k: syn.render_left(k, cfg.texture_image_scale)) for k in mem][: cfg.view_max_candidates]
        scene = make_scene(V, F)
        vertex_colours(V, vertex_normals(V, F), vv, cfg, scene)
        sv, sf, _ = simplify(V, F, int(len(F) * cfg.lod_face_fractions[1]))
        texture_mesh(sv, sf, vv, cfg, scene)
    done.set()
    q.put({"area_m2": north_m * east_m, "n_pairs": len(pms), "n_cells": len(plan), "rss_before_cells_mb": base_mb,
           "peak_rss_during_cells_mb": peak["mb"], "cell_work_mb": peak["mb"] - base_mb,
           "process_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def _xatlas_worker(V, F, texel, q) -> None:
    from meshing.config import MeshConfig
    from meshing.texture import parametrize

    t = time.perf_counter()
    _, _, _, size = parametrize(V, F, MeshConfig(texture_parametrization="xatlas", texture_texel_m=texel))
    q.put((time.perf_counter() - t, size))


def xatlas_time(V, F, texel: float, timeout_s: float) -> str:
    """xatlas's parametrisation of a mesh in a spawned process, given up after timeout_s (it holds the GIL)."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_xatlas_worker, args=(V, F, texel, q))
    t = time.perf_counter()
    p.start()
    p.join(timeout_s)
    if p.is_alive():
        p.terminate()
        p.join()
        return f"> {timeout_s:.0f} s (stopped)"
    dt, size = q.get()
    return f"{dt:.1f} s, {size} px (process {time.perf_counter() - t:.1f} s)"


def steep_timings(cells: list[str], xatlas_timeout_s: float) -> None:
    """Texture (parametrisation + atlas fill from views), LOD and ortho per triangle on the synthetic steep bommie
    against the flat floor of the same triangle size (tests/meshing/steep_mesh.py); then the parametrisations alone
    on given cell meshes (e.g. a reef dive's meshing/cells/<cell>.lod1.ply), xatlas in a process with a timeout."""
    import sys

    from meshing.config import MeshConfig
    from meshing.lod import level_error, simplify
    from meshing.ortho import AtlasPart, make_grid, ortho_tile_from_atlases
    from meshing.texture import parametrize, texture_mesh
    from core.geo import LocalFrame

    sys.path.insert(0, str(REPO / "tests" / "meshing"))
    from steep_mesh import flat_mesh, render_views, steep_mesh

    cfg = MeshConfig()
    frame = LocalFrame(-33.84, 151.26)
    rows = {}
    for name, (V, F) in (("flat", flat_mesh()), ("steep", steep_mesh())):
        views, scene = render_views(V, F)
        t = time.perf_counter()
        _, _, _, size = parametrize(V, F, cfg)
        t_param = time.perf_counter() - t
        t = time.perf_counter()
        tm = texture_mesh(V, F, views, cfg, scene)
        t_tex = time.perf_counter() - t
        t = time.perf_counter()
        Vs, Fs, _ = simplify(V, F, int(len(F) * 0.2))
        level_error(V, Vs, Fs)
        t_lod = time.perf_counter() - t
        part = AtlasPart(tm.vertices, tm.triangles, tm.uv, tm.atlas, tm.valid, (-1.5, -1.5, 1.5, 1.5))
        grid = make_grid((-1.5, -1.5, 1.5, 1.5), cfg.ortho_resolution_m, frame)
        t = time.perf_counter()
        ortho_tile_from_atlases(grid, frame, slice(0, grid.height), slice(0, grid.width), [part], 0.0)
        t_ortho = time.perf_counter() - t
        n = len(F)
        rows[name] = {"faces": n, "atlas_px": size, "param_s": t_param, "texture_s": t_tex,
                      "texture_us_per_face": 1e6 * t_tex / n, "lod_us_per_face": 1e6 * t_lod / n,
                      "ortho_s": t_ortho}
        print(name, json.dumps({k: round(float(v), 3) for k, v in rows[name].items()}))
    print("texture time per face steep / flat:",
          round(rows["steep"]["texture_us_per_face"] / rows["flat"]["texture_us_per_face"], 2))
    V, F = steep_mesh()
    print("xatlas on the synthetic steep mesh:", xatlas_time(V, F, cfg.texture_texel_m, xatlas_timeout_s))
    from core.formats.ply import read_ply

    for path in cells:
        V, F, _ = read_ply(path)
        t = time.perf_counter()
        _, _, _, size = parametrize(V, F, MeshConfig(texture_parametrization="charts"))
        print(f"{path}: {len(F)} faces; charts {time.perf_counter() - t:.2f} s, {size} px; xatlas",
              xatlas_time(V, F, cfg.texture_texel_m, xatlas_timeout_s))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-images", action="store_true", help="do not write docs/img/blend_*.png")
    ap.add_argument("--demo-only", action="store_true", help="only write docs/img/blend_*.png")
    ap.add_argument("--memory-only", action="store_true", help="only the memory runs")
    ap.add_argument("--memory-sizes", default="5x3.2,10x3.2", help="dive sizes (north x east, m) of the memory runs")
    ap.add_argument("--steep", action="store_true", help="only the steep-cell figures (texture, LOD, ortho)")
    ap.add_argument("--cells", nargs="*", default=[], help="--steep: also parametrise these cell meshes (PLY)")
    ap.add_argument("--xatlas-timeout", type=float, default=120.0, help="--steep: give xatlas this long (s)")
    args = ap.parse_args()
    if args.steep:
        steep_timings(args.cells, args.xatlas_timeout)
        return
    if args.demo_only:
        blend_demo(REPO / "docs" / "img")
        return
    size = (2.4, 2.4) if args.quick else (4.0, 3.2)
    if not args.memory_only:
        res = timings(*size, None if args.no_images else REPO / "docs" / "img")
        print(json.dumps({k: (round(float(v), 5) if isinstance(v, (float, np.floating)) else v)
                          for k, v in res.items()}, indent=1))
    if args.quick:
        return
    ctx = mp.get_context("spawn")  # fork after OpenCV/Open3D threads can deadlock
    for dims in [tuple(float(v) for v in d.split("x")) for d in args.memory_sizes.split(",")]:
        q = ctx.Queue()
        p = ctx.Process(target=memory_run, args=(*dims, q))
        p.start()
        r = q.get()
        p.join()
        print("memory", json.dumps({k: round(float(v), 1) for k, v in r.items()}))


if __name__ == "__main__":
    main()
