"""Accuracy of a processed simulated dive against its truth (`truth/`): every acceptance figure, in one place.

Every function takes arrays or typed objects; the `evaluate` stage (pipeline.stages_evaluate) reads the files. On a
real dive (no truth) the stage records that there is nothing to compare.

Definitions (also in the report):
* Trajectories: navigation.metrics (ATE unaligned and SE(3)-aligned, RPE per 10 m, 2-sigma share, crossovers).
* Imaged area: terrain points (on a `grid_m` grid) that project inside both images of at least one true stereo
  pair (the area stereo can reconstruct; the area seen by a left image alone is reported beside it).
* Mesh accuracy: unsigned distance from each model vertex over the imaged area to the true terrain mesh, as
  georeferenced ("unaligned": includes the navigation's absolute error) and after moving the model by the rigid
  alignment of the final trajectory to the truth ("aligned": the model's own shape, as OpenSfM/COLMAP evaluations).
* Coverage: share of imaged-area grid points where a vertical ray meets the model within 10 cm of the truth.
* Bathymetry: RMSE of the depth band against the true terrain at each valid pixel centre over the imaged area.
* Orthomosaic geometric error: the true albedo ortho is resampled onto the orthomosaic's grid; SIFT matches between
  the two (ratio test, displacement under 20 px) give the displacement in orthomosaic pixels.
* Loop closures: an accepted closure is correct when its error against the true relative pose is under 5 cm and
  1 deg. A true crossover pose is a pose whose true footprint overlaps (centres closer than half the footprint)
  that of a pose at least `min_gap` pairs away; it is covered when an accepted closure links it to such a pose.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from core.formats.geotiff import open_geotiff, pixel_centres, read_geotiff, window

logger = logging.getLogger(__name__)


IMAGED_GRID_M = 0.05
"""Spacing of the lattice of imaged points (imaged_grids) that the model and map figures are taken on."""


def terrain_scene(terrain_mesh):
    """An Open3D RaycastingScene of a trimesh/open3d mesh (float32)."""
    import open3d as o3d

    if not isinstance(terrain_mesh, o3d.t.geometry.TriangleMesh):
        v = np.asarray(terrain_mesh.vertices, dtype=np.float32)
        f = np.asarray(terrain_mesh.faces if hasattr(terrain_mesh, "faces") else terrain_mesh.triangles,
                       dtype=np.uint32)
        m = o3d.t.geometry.TriangleMesh()
        m.vertex.positions = o3d.core.Tensor(v)
        m.triangle.indices = o3d.core.Tensor(f)
        terrain_mesh = m
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(terrain_mesh)
    return scene


def vertical_hits(scene, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """Depth (z down, m) where a vertical ray from above meets the scene at each (north, east); NaN on a miss."""
    import open3d as o3d

    rays = np.zeros((len(north_m), 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2] = north_m, east_m, -1000.0
    rays[:, 5] = 1.0
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    z = -1000.0 + t
    z[~np.isfinite(t)] = np.nan
    return z


def _seen_by(pts: np.ndarray, world_T_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Which points project inside an undistorted pinhole image of `size`, in front of the camera."""
    cam_T_world = np.linalg.inv(world_T_cam)
    p = pts @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    front = p[:, 2] > 0.05
    z = np.where(front, p[:, 2], 1.0)
    u = K[0, 0] * p[:, 0] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    w, h = size
    return front & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)


def imaged_grid(truth_cam, calib, scene, bounds_ne: tuple[float, float, float, float],
                grid_m: float = IMAGED_GRID_M,
                stereo: bool = True) -> np.ndarray:
    """(M, 3) terrain points on a grid that at least one true stereo pair sees: inside the left image and, with
    `stereo`, inside the right image of the same pair too (only there can stereo triangulate)."""
    both, left = imaged_grids(truth_cam, calib, scene, bounds_ne, grid_m)
    return both if stereo else left


def imaged_grids(truth_cam, calib, scene, bounds_ne: tuple[float, float, float, float],
                 grid_m: float = IMAGED_GRID_M) -> tuple[np.ndarray, np.ndarray]:
    """imaged_grid's two point sets in one pass: (seen by both images of a pair, seen by a left image)."""
    from scipy.spatial import cKDTree

    n0, n1, e0, e1 = bounds_ne
    N, E = np.meshgrid(np.arange(n0, n1, grid_m), np.arange(e0, e1, grid_m), indexing="ij")
    n, e = N.ravel(), E.ravel()
    z = vertical_hits(scene, n, e)
    ok = np.isfinite(z)
    pts = np.column_stack([n[ok], e[ok], z[ok]])
    seen_both = np.zeros(len(pts), bool)
    seen_left = np.zeros(len(pts), bool)
    if len(pts) == 0:
        return pts, pts
    left_T_right = np.linalg.inv(calib.right_T_left)
    tree = cKDTree(pts[:, :2])
    z_mean = pts[:, 2].mean()
    for T in truth_cam.world_T_x:
        c = T[:3, 3]
        # the grid points near the camera (an L1 ball three altitudes wide), found by the tree, not a full scan
        idx = np.asarray(tree.query_ball_point(c[:2], 3 * max(1.0, abs(z_mean - c[2])), p=1), int)
        if len(idx) == 0:
            continue
        inside = _seen_by(pts[idx], T, calib.K_left, calib.image_size)
        seen_left[idx[inside]] = True
        inside &= _seen_by(pts[idx], T @ left_T_right, calib.K_right, calib.image_size)
        seen_both[idx[inside]] = True
    return pts[seen_both], pts[seen_left]


def mesh_error(model_vertices: np.ndarray, truth_scene, imaged_pts: np.ndarray, grid_m: float = 0.05,
               max_vertices: int = 1_000_000) -> dict:
    """Distance of the model's vertices over the imaged area to the truth (median, p95), on a seeded random sample
    of at most max_vertices vertices (a survey model has 8 M; the sample's median and 95th percentile are within
    about 0.1 % of the whole's)."""
    from scipy.spatial import cKDTree

    v = np.asarray(model_vertices)
    if len(v) > max_vertices:
        v = v[np.sort(np.random.default_rng(0).choice(len(v), max_vertices, replace=False))]
    dist = _imaged_distances(v, truth_scene, cKDTree(imaged_pts[:, :2]), grid_m).astype(float)
    return _error_figures(dist, len(imaged_pts), grid_m)


def _imaged_distances(v: np.ndarray, truth_scene, imaged_tree, grid_m: float) -> np.ndarray:
    """float32 distances to the truth of the vertices within grid_m of an imaged point (imaged_tree: a cKDTree of
    their north/east, None for none)."""
    import open3d as o3d

    if imaged_tree is None or not len(v):
        return np.zeros(0, np.float32)
    d_near, _ = imaged_tree.query(v[:, :2], distance_upper_bound=grid_m)
    v = v[np.isfinite(d_near)].astype(np.float32)
    return truth_scene.compute_distance(o3d.core.Tensor(v)).numpy() if len(v) else np.zeros(0, np.float32)


def _error_figures(dist: np.ndarray, n_imaged: int, grid_m: float) -> dict:
    return {"mesh_vertices_compared": int(len(dist)),
            "mesh_error_median_m": float(np.median(dist)) if len(dist) else float("nan"),
            "mesh_error_p95_m": float(np.percentile(dist, 95)) if len(dist) else float("nan"),
            "imaged_area_m2": float(n_imaged * grid_m**2)}


def covered_share(z_model: np.ndarray, imaged_pts: np.ndarray, tol_m: float = 0.10) -> float:
    """Share of the imaged points whose model depth z_model (NaN: none) is within `tol_m` of their own."""
    covered = np.isfinite(z_model) & (np.abs(z_model - imaged_pts[:, 2]) < tol_m)
    return float(covered.mean()) if len(covered) else 0.0


def lattice_depths(vertices: np.ndarray, faces: np.ndarray, north_m: np.ndarray, east_m: np.ndarray,
                   grid_m: float) -> np.ndarray:
    """vertical_hits of a mesh at points on a lattice of spacing grid_m (imaged_grids' points): the depth of its
    first surface from above, NaN where there is none, found by rasterising the triangles onto the lattice.

    It stands in for a raycasting scene of the model, whose build for a survey model (15 M triangles) costs far more
    than a few 100,000 vertical rays are worth: the model's triangles (~1 cm) are far smaller than the lattice, so
    most hold no node."""
    return lattice_depths_of([(vertices, faces)], north_m, east_m, grid_m)


def lattice_depths_of(meshes, north_m: np.ndarray, east_m: np.ndarray, grid_m: float) -> np.ndarray:
    """lattice_depths of the first surface from above of several meshes together ((vertices, faces) each, one at a
    time in memory: a generator may read them)."""
    from meshing.raster import barycentric, lattice_candidates

    ne = np.column_stack([north_m, east_m]).astype(float)
    if len(ne) == 0:
        return np.zeros(0)
    origin = ne.min(axis=0)
    ij = np.rint((ne - origin) / grid_m).astype(np.int64)
    if np.abs(origin + ij * grid_m - ne).max() > 1e-6 * grid_m + 1e-9:
        raise ValueError(f"lattice_depths: the points are not on a lattice of {grid_m} m")
    shape = ij.max(axis=0) + 1
    z_first = np.full(shape, np.inf)
    for vertices, faces in meshes:
        V = np.asarray(vertices, float)
        va, vb = (V[:, 0] - origin[0]) / grid_m, (V[:, 1] - origin[1]) / grid_m  # lattice units: nodes are integers
        for c0 in range(0, len(faces), 2_000_000):  # bounds the corner arrays (a survey model has 15 M triangles)
            f = np.asarray(faces[c0:c0 + 2_000_000], np.int64).T
            ca, cb = va[f], vb[f]
            for t, i, j in lattice_candidates(ca, cb, tuple(shape)):
                w1, w2 = barycentric(ca[:, t], cb[:, t], i, j)
                eps = 1e-9  # a node on an edge belongs to both triangles (triangles seen edge-on have NaN weights)
                ok = (w1 >= -eps) & (w2 >= -eps) & (w1 + w2 <= 1 + eps)
                z = V[f[:, t[ok]], 2]
                z = z[0] + w1[ok] * (z[1] - z[0]) + w2[ok] * (z[2] - z[0])
                np.minimum.at(z_first, (i[ok], j[ok]), z)  # z down: the first surface from above is the least z
    z = z_first[ij[:, 0], ij[:, 1]]
    z[~np.isfinite(z)] = np.nan
    return z


def mesh_accuracy(model_vertices: np.ndarray, model_faces: np.ndarray, truth_scene, imaged_pts: np.ndarray,
                  grid_m: float = IMAGED_GRID_M) -> dict:
    """Distance of the model to the truth over the imaged area, and the share of the imaged area it covers."""
    out = mesh_error(model_vertices, truth_scene, imaged_pts, grid_m)
    z = lattice_depths(model_vertices, model_faces, imaged_pts[:, 0], imaged_pts[:, 1], grid_m)
    out["coverage_share"] = covered_share(z, imaged_pts)
    return out


class Mesh:
    """Vertices (N, 3) and triangles (M, 3) as terrain_scene takes them (trimesh's attribute names)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices, self.faces = vertices, faces


def raster_pixel_centres_local(path: Path, frame) -> tuple[np.ndarray, np.ndarray, object]:
    """(north, east) of every pixel centre of a GeoTIFF in the dive's local frame, whatever its CRS."""
    from pyproj import Transformer

    with open_geotiff(path) as ds:
        rows, cols = np.mgrid[0:ds.height, 0:ds.width]
        xs, ys = pixel_centres(ds.transform, rows, cols)
        t = Transformer.from_crs(ds.crs, frame.proj4, always_xy=True)
        east, north = t.transform(xs, ys)
        return np.asarray(north), np.asarray(east), ds.profile


def bathymetry_error(path: Path, frame, truth_scene, imaged_pts: np.ndarray, grid_m: float = 0.05,
                     truth_T_est: np.ndarray | None = None) -> dict:
    """Depth error of the bathymetry band; with `truth_T_est` each (north, east, depth) sample is first moved by
    the rigid alignment of the trajectory, so the figure measures the map's shape, not the georeferencing."""
    from scipy.spatial import cKDTree

    north, east, _ = raster_pixel_centres_local(path, frame)
    raster = read_geotiff(path)
    depth = raster.bands[0].astype(float).ravel()
    nodata = raster.nodata
    valid = np.isfinite(depth) & ((depth != nodata) if nodata is not None else True)
    pts = np.column_stack([north, east, depth])[valid]
    if truth_T_est is not None:
        pts = pts @ truth_T_est[:3, :3].T + truth_T_est[:3, 3]
    d, _ = cKDTree(imaged_pts[:, :2]).query(pts[:, :2], distance_upper_bound=grid_m)
    pts = pts[np.isfinite(d)]
    z_true = vertical_hits(truth_scene, pts[:, 0], pts[:, 1])
    err = pts[:, 2] - z_true
    err = err[np.isfinite(err)]
    return {"bathymetry_rmse_m": float(np.sqrt(np.mean(err**2))) if len(err) else float("nan"),
            "bathymetry_bias_m": float(np.mean(err)) if len(err) else float("nan"),
            "bathymetry_pixels_compared": int(len(err))}


def _hat_weights(n: int, knots: np.ndarray) -> np.ndarray:
    """(n, len(knots)) linear-interpolation weights of the positions 0..n-1 between increasing knots."""
    x = np.arange(n, dtype=float)
    k = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    t = (x - knots[k]) / (knots[k + 1] - knots[k])
    W = np.zeros((n, len(knots)))
    W[np.arange(n), k] = 1.0 - t
    W[np.arange(n), k + 1] = t
    return W


def lattice_map(fn, height: int, width: int, step: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A smooth map (rows, cols) -> (a, b) of every pixel of a height x width grid, row-major (h*w,) each:
    `fn` evaluated exactly on a lattice every `step` pixels (and on the last row and column), bilinear between."""
    kr = np.unique(np.r_[np.arange(0, height, step), height - 1]).astype(float)
    kc = np.unique(np.r_[np.arange(0, width, step), width - 1]).astype(float)
    if len(kr) < 2 or len(kc) < 2:  # a single row or column: exactly
        rows, cols = np.mgrid[0:height, 0:width]
        a, b = fn(rows.ravel(), cols.ravel())
        return np.asarray(a, float), np.asarray(b, float)
    R, C = np.meshgrid(kr, kc, indexing="ij")
    a, b = fn(R.ravel(), C.ravel())
    Wr, Wc = _hat_weights(height, kr), _hat_weights(width, kc)
    return tuple((Wr @ np.asarray(v, float).reshape(R.shape) @ Wc.T).ravel() for v in (a, b))


def truth_on_ortho(ortho_path: Path, truth_texture_path: Path, frame, truth_T_est: np.ndarray | None = None,
                   seafloor_depth_m: float = 0.0, window_px: int = 1024, max_windows: int = 16):
    """Windows of the orthomosaic with the true albedo ortho sampled at the same places: yields (ortho (3, h, w)
    float32, alpha (h, w) or None, truth (3, h, w) float32 (0 outside the truth), the window's transform, the
    orthomosaic's CRS); with `truth_T_est` the places are first moved by the trajectory's rigid alignment.

    At most `max_windows` windows of `window_px` that are mostly mapped, evenly spread, reading only the matching part
    of the true texture for each: a whole-survey orthomosaic (9k x 9k px) does not fit in memory as per-pixel
    coordinates."""
    import cv2
    from pyproj import Transformer

    with open_geotiff(ortho_path) as o, open_geotiff(truth_texture_path) as t:
        to_local = Transformer.from_crs(o.crs, frame.proj4, always_xy=True)
        to_tex = Transformer.from_crs(frame.proj4, t.crs, always_xy=True)
        # which windows are mostly mapped: the alpha band at 1/16 resolution
        step = 16
        small = o.read(4 if o.count >= 4 else 1, out_shape=(max(1, o.height // step), max(1, o.width // step)))
        wins = []
        for r0 in range(0, o.height, window_px):
            for c0 in range(0, o.width, window_px):
                h, w = min(window_px, o.height - r0), min(window_px, o.width - c0)
                part = small[r0 // step:(r0 + h) // step + 1, c0 // step:(c0 + w) // step + 1]
                if h >= 64 and w >= 64 and part.size and (part > 0).mean() > 0.3:
                    wins.append(window(c0, r0, w, h))
        if len(wins) > max_windows:
            wins = [wins[k] for k in np.linspace(0, len(wins) - 1, max_windows).round().astype(int)]
        for win in wins:
            ortho = o.read([1, 2, 3], window=win).astype(np.float32)
            alpha = o.read(4, window=win) if o.count >= 4 else None
            wt = o.window_transform(win)

            def texture_px(rows, cols):
                """True-texture (col, row) of orthomosaic pixel centres of this window."""
                xs, ys = pixel_centres(wt, rows, cols)
                east, north = to_local.transform(xs, ys)
                if truth_T_est is not None:
                    # Map points lie on the seafloor: move them at its depth (a small tilt of the alignment times
                    # the depth of the frame's origin would otherwise look like a shift).
                    ne = np.column_stack([north, east, np.full_like(north, seafloor_depth_m)]) \
                        @ truth_T_est[:3, :3].T + truth_T_est[:3, 3]
                    north, east = ne[:, 0], ne[:, 1]
                x, y = to_tex.transform(east, north)
                return ~t.transform * (np.asarray(x), np.asarray(y))

            # the map is smooth (projections and a rigid motion): exact on a 32 px lattice, bilinear in between
            # (under a micropixel off), in place of two projections of each of a million pixels
            col, row = lattice_map(texture_px, int(win.height), int(win.width))
            c_lo, r_lo = int(max(0, np.floor(col.min()) - 2)), int(max(0, np.floor(row.min()) - 2))
            c_hi, r_hi = int(min(t.width, np.ceil(col.max()) + 3)), int(min(t.height, np.ceil(row.max()) + 3))
            if c_hi <= c_lo or r_hi <= r_lo:
                continue
            tex = t.read([1, 2, 3], window=window(c_lo, r_lo, c_hi - c_lo, r_hi - r_lo)).astype(np.float32)
            map_x = (col - 0.5 - c_lo).reshape(ortho.shape[1:]).astype(np.float32)
            map_y = (row - 0.5 - r_lo).reshape(ortho.shape[1:]).astype(np.float32)
            truth = np.stack([cv2.remap(tex[b], map_x, map_y, cv2.INTER_LINEAR, borderValue=0) for b in range(3)])
            yield ortho, alpha, truth, wt, o.crs


def ortho_geometric_error(ortho_path: Path, truth_texture_path: Path, frame,
                          truth_T_est: np.ndarray | None = None, seafloor_depth_m: float = 0.0,
                          window_px: int = 1024, max_windows: int = 16) -> dict:
    """Displacement (orthomosaic pixels) of SIFT matches between the orthomosaic and the true albedo ortho sampled
    at the same places (truth_on_ortho)."""
    import cv2

    def grey(img: np.ndarray) -> np.ndarray:
        g = img.mean(axis=0)
        lo, hi = np.percentile(g[g > 0], [1, 99]) if (g > 0).any() else (0, 1)
        return np.clip((g - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)

    dists = []
    for ortho, alpha, truth, _, _ in truth_on_ortho(ortho_path, truth_texture_path, frame, truth_T_est,
                                                     seafloor_depth_m, window_px, max_windows):
        a, b = grey(ortho), grey(truth)
        mask = ((alpha > 0) if alpha is not None else (ortho.sum(0) > 0)) & (truth.sum(0) > 0)
        mask = mask.astype(np.uint8) * 255
        sift = cv2.SIFT_create(nfeatures=4000)
        ka, da = sift.detectAndCompute(a, mask)
        kb, db = sift.detectAndCompute(b, mask)
        if da is None or db is None or len(ka) < 10 or len(kb) < 10:
            continue
        matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
        good = [m for m, n in (p for p in matches if len(p) == 2) if m.distance < 0.8 * n.distance]
        if good:
            pa = np.array([ka[m.queryIdx].pt for m in good])
            pb = np.array([kb[m.trainIdx].pt for m in good])
            dists.append(np.linalg.norm(pa - pb, axis=1))
    d = np.concatenate(dists) if dists else np.zeros(0)
    d = d[d < 20]
    return {"ortho_matches": int(len(d)), "ortho_windows": len(dists),
            "ortho_error_median_px": float(np.median(d)) if len(d) else float("nan"),
            "ortho_error_p90_px": float(np.percentile(d, 90)) if len(d) else float("nan")}


COLOUR_BLOCK_M = 0.04
"""The orthomosaic and the true albedo are compared in blocks of about this size: the map's registration error (a
pixel or two) then barely enters the colour figures."""


def ortho_colour_error(ortho_path: Path, truth_texture_path: Path, frame, camera_ne: np.ndarray,
                       truth_T_est: np.ndarray | None = None, seafloor_depth_m: float = 0.0,
                       strip_gap: int = 10, seam_step_m: float = 0.3, max_windows: int = 16) -> dict:
    """The orthomosaic's colours against the true albedo (linear, x 255), over the mapped area.

    * colour error: per channel, the orthomosaic is fitted to the truth by a gain and an offset (least squares; a
      map's colours are right up to the camera's scale and balance), and the RMS of what is left is taken, in
      albedo x 255 and relative to the truth's mean; also with a gain alone (no offset).
    * seam step between strips: each map block is given to the image whose true camera is nearest (the one that
      coloured it, near enough); two blocks `seam_step_m` apart whose images are more than `strip_gap` pairs apart
      in the dive lie on either side of a seam between strips. The figure is the mean absolute difference of the
      fitted colour error (smoothed over a few blocks) across such seams, against the same within strips.
    camera_ne: (N, 2) true north/east of the left cameras, in pair order.
    """
    import cv2
    from pyproj import Transformer
    from scipy.spatial import cKDTree

    o_all, t_all, lab_all, offsets = [], [], [], []
    tree = cKDTree(np.asarray(camera_ne, float))
    to_local = None
    for ortho, alpha, truth, wt, crs in truth_on_ortho(ortho_path, truth_texture_path, frame, truth_T_est,
                                                        seafloor_depth_m, 1024, max_windows):
        if to_local is None:
            to_local = Transformer.from_crs(crs, frame.proj4, always_xy=True)
        f = max(1, int(round(COLOUR_BLOCK_M / abs(wt.a))))
        valid = ((alpha > 0) if alpha is not None else (ortho.sum(0) > 0)) & (truth.sum(0) > 0)
        h, w = valid.shape[0] // f * f, valid.shape[1] // f * f
        if h == 0 or w == 0:
            continue

        def blocks(a: np.ndarray) -> np.ndarray:
            return a[..., :h, :w].reshape(a.shape[:-2] + (h // f, f, w // f, f)).mean(axis=(-3, -1))

        vb = blocks(valid.astype(np.float32)) > 0.999
        ob, tb = blocks(ortho), blocks(truth)
        rows, cols = np.mgrid[0:h // f, 0:w // f]
        xs, ys = pixel_centres(wt, (rows.ravel() * f + (f - 1) / 2), (cols.ravel() * f + (f - 1) / 2))
        east, north = to_local.transform(xs, ys)
        _, near = tree.query(np.column_stack([north, east]))
        o_all.append(ob)
        t_all.append(tb)
        lab_all.append(np.where(vb, near.reshape(vb.shape), -1))
        offsets.append(max(1, int(round(seam_step_m / (abs(wt.a) * f)))))
    if not o_all:
        return {}
    O = np.concatenate([o[:, lab >= 0] for o, lab in zip(o_all, lab_all)], axis=1).astype(float)
    T = np.concatenate([t[:, lab >= 0] for t, lab in zip(t_all, lab_all)], axis=1).astype(float)
    out: dict = {}
    affine = []
    for c, name in enumerate(("red", "green", "blue")):
        A = np.column_stack([O[c], np.ones(O.shape[1])])
        (g, b), *_ = np.linalg.lstsq(A, T[c], rcond=None)
        affine.append((g, b))
        rmse = float(np.sqrt(np.mean((g * O[c] + b - T[c]) ** 2)))
        gain = float(O[c] @ T[c] / max(O[c] @ O[c], 1e-12))
        out[f"ortho colour RMSE, {name} (albedo x 255)"] = rmse
        out[f"ortho colour RMSE, {name}, gain only (albedo x 255)"] = float(np.sqrt(np.mean((gain * O[c] - T[c]) ** 2)))
        out[f"ortho colour RMSE, {name} (% of the mean albedo)"] = 100 * rmse / max(float(T[c].mean()), 1e-9)
    out["ortho colour RMSE, mean of channels (albedo x 255)"] = float(np.mean(
        [out[f"ortho colour RMSE, {n} (albedo x 255)"] for n in ("red", "green", "blue")]))
    out["ortho colour blocks compared"] = int(O.shape[1])
    seam, within = [], []
    for ob, tb, lab, d in zip(o_all, t_all, lab_all, offsets):
        err = np.stack([g * ob[c] + b - tb[c] for c, (g, b) in enumerate(affine)])
        ok = (lab >= 0).astype(np.float32)
        # the error smoothed over about half the step: the texture's own noise averages out, a seam's step stays
        k = max(3, 2 * (d // 2) + 1)
        num = np.stack([cv2.blur(np.where(lab >= 0, e, 0).astype(np.float32), (k, k)) for e in err])
        den = cv2.blur(ok, (k, k))
        sm = num / np.maximum(den, 1e-6)
        for dy, dx in ((0, d), (d, 0)):
            a_lab, b_lab = lab[:lab.shape[0] - dy, :lab.shape[1] - dx], lab[dy:, dx:]
            both = (a_lab >= 0) & (b_lab >= 0)
            diff = np.abs(sm[:, :lab.shape[0] - dy, :lab.shape[1] - dx] - sm[:, dy:, dx:]).mean(axis=0)
            gap = np.abs(a_lab - b_lab)
            seam.append(diff[both & (gap > strip_gap)])
            within.append(diff[both & (gap <= 1)])
    seam_d, within_d = np.concatenate(seam), np.concatenate(within)
    if len(seam_d):
        out["seam step between strips (albedo x 255)"] = float(seam_d.mean())
        out["seam block pairs compared"] = int(len(seam_d))
    if len(within_d):
        out["colour step within a strip (albedo x 255)"] = float(within_d.mean())
    return out


def _affine_rmse(est: np.ndarray, truth: np.ndarray, what: str) -> dict:
    """Per-channel RMSE of est (3, N) against truth (3, N) after a least-squares gain and offset, and with a gain
    alone, in albedo x 255 (module docstring of ortho_colour_error)."""
    out: dict = {}
    rmses = []
    for c, name in enumerate(("red", "green", "blue")):
        A = np.column_stack([est[c], np.ones(est.shape[1])])
        (g, b), *_ = np.linalg.lstsq(A, truth[c], rcond=None)
        rmse = float(np.sqrt(np.mean((g * est[c] + b - truth[c]) ** 2)))
        gain = float(est[c] @ truth[c] / max(est[c] @ est[c], 1e-12))
        rmses.append(rmse)
        out[f"{what} colour RMSE, {name} (albedo x 255)"] = rmse
        out[f"{what} colour RMSE, {name}, gain only (albedo x 255)"] = float(np.sqrt(np.mean((gain * est[c]
                                                                                            - truth[c]) ** 2)))
        out[f"{what} colour RMSE, {name} (% of the mean albedo)"] = 100 * rmse / max(float(truth[c].mean()), 1e-9)
    out[f"{what} colour RMSE, mean of channels (albedo x 255)"] = float(np.mean(rmses))
    return out


def model_colour_error(vertices: np.ndarray, colours: np.ndarray, truth_texture_path: Path, frame) -> dict:
    """The model's vertex colours against the true albedo (linear, x 255) below them, as ortho_colour_error does
    for the map: in 4 cm ground blocks (mean vertex colour against the mean albedo at the vertices), per channel
    after a gain and offset. vertices: (N, 3) local NED in the truth's frame (aligned); unseen (black) vertices are
    left out."""
    return model_colour_figures([model_colour_blocks(vertices, colours, truth_texture_path, frame)])


def model_colour_blocks(vertices: np.ndarray, colours: np.ndarray, truth_texture_path: Path, frame) -> dict | None:
    """model_colour_error's sums over the 4 cm blocks of some of the model's vertices (a cell's), which
    model_colour_figures joins: block keys (B, 2), vertex counts (B,), colour and albedo sums (3, B); None when no
    vertex is seen."""
    from pyproj import Transformer
    from scipy.ndimage import map_coordinates

    v = np.asarray(vertices, float)
    col = np.asarray(colours, float)
    seen = col.sum(axis=1) > 0
    v, col = v[seen], col[seen]
    if len(v) == 0:
        return None
    with open_geotiff(truth_texture_path) as t:
        x, y = Transformer.from_crs(frame.proj4, t.crs, always_xy=True).transform(v[:, 1], v[:, 0])
        cc, rr = ~t.transform * (np.asarray(x), np.asarray(y))
        c0, r0 = int(max(0, np.floor(cc.min()) - 2)), int(max(0, np.floor(rr.min()) - 2))
        c1, r1 = int(min(t.width, np.ceil(cc.max()) + 3)), int(min(t.height, np.ceil(rr.max()) + 3))
        tex = t.read([1, 2, 3], window=window(c0, r0, c1 - c0, r1 - r0)).astype(np.float32)
    truth = np.stack([map_coordinates(tex[b], [rr - 0.5 - r0, cc - 0.5 - c0], order=1, mode="constant", cval=0)
                      for b in range(3)])
    ok = truth.sum(axis=0) > 0
    key = np.floor(v[ok, :2] / COLOUR_BLOCK_M).astype(np.int64)
    keys, block = np.unique(key, axis=0, return_inverse=True)
    block = block.ravel()
    return {"keys": keys, "n": np.bincount(block, minlength=len(keys)),
            "est": np.stack([np.bincount(block, col[ok, c], len(keys)) for c in range(3)]),
            "truth": np.stack([np.bincount(block, truth[c, ok], len(keys)) for c in range(3)])}


def model_colour_figures(parts) -> dict:
    """model_colour_error's figures from the block sums of the model's parts (model_colour_blocks; a block that
    straddles two parts is joined): blocks of at least 3 vertices."""
    parts = [p for p in parts if p is not None and len(p["keys"])]
    if not parts:
        return {}
    keys, block = np.unique(np.concatenate([p["keys"] for p in parts]), axis=0, return_inverse=True)
    block = block.ravel()
    n = np.bincount(block, np.concatenate([p["n"] for p in parts]), len(keys))
    keep = n >= 3
    est, tru = (np.stack([np.bincount(block, np.concatenate([p[k][c] for p in parts]), len(keys))
                          for c in range(3)])[:, keep] / n[keep] for k in ("est", "truth"))
    out = _affine_rmse(est, tru, "model")
    out["model colour blocks compared"] = int(keep.sum())
    return out


def model_part_figures(cells, terrain_path: str | Path, imaged: np.ndarray, left_only: np.ndarray,
                       truth_T_est: np.ndarray | None, truth_texture_path: Path | None, frame, share: float,
                       grid_m: float = IMAGED_GRID_M, margin_m: float = 1.0) -> dict:
    """The model's figures for some of its cells, for model_figures to join, so that no process holds the whole
    model (a whole dive's is over 100 M vertices).

    cells: (k, path) of each cell's coloured mesh, k its place among all the model's cells (it seeds the cell's
    sample). share: the share of the model's vertices that mesh_error's sample takes (each cell samples its own,
    so the sample does not depend on how the cells are grouped). The true terrain is cropped to the cells' extent
    plus margin_m: a vertex's distance is exact while it is under margin_m.

    Returns the sampled vertices' distances to the truth (unaligned and aligned), the depths of the model on the
    lattice nodes of imaged + left_only inside the cells' extent (indices into their concatenation), and the
    colour block sums (model_colour_blocks)."""
    from scipy.spatial import cKDTree

    from core.formats.ply import read_ply

    R, t = (np.eye(3), np.zeros(3)) if truth_T_est is None else (truth_T_est[:3, :3], truth_T_est[:3, 3])
    meshes, samples = [], []
    for k, path in cells:
        V, F, C = read_ply(path)
        pick = np.random.default_rng([0, int(k)]).random(len(V)) < share if share < 1 else slice(None)
        samples.append(V[pick])
        Va = V @ R.T + t
        meshes.append((Va, F, C))
    if not meshes or not sum(len(v) for v, _, _ in meshes):
        return {}
    lo = np.min([v[:, :2].min(axis=0) for v, _, _ in meshes if len(v)] +
                [s[:, :2].min(axis=0) for s in samples if len(s)], axis=0)
    hi = np.max([v[:, :2].max(axis=0) for v, _, _ in meshes if len(v)] +
                [s[:, :2].max(axis=0) for s in samples if len(s)], axis=0)

    def inside(p: np.ndarray, pad: float) -> np.ndarray:
        return np.all((p[:, :2] >= lo - pad) & (p[:, :2] <= hi + pad), axis=1)

    TV, TF, _ = read_ply(terrain_path)
    scene = terrain_scene(Mesh(TV, TF[inside(TV, margin_m)[TF].any(axis=1)]))
    near = imaged[inside(imaged, grid_m)]
    tree = cKDTree(near[:, :2]) if len(near) else None

    sample_a = [s @ R.T + t for s in samples]
    out = {"dist_unaligned": np.concatenate([_imaged_distances(s, scene, tree, grid_m) for s in samples]),
           "dist": np.concatenate([_imaged_distances(s, scene, tree, grid_m) for s in sample_a])}
    both = np.concatenate([imaged, left_only])
    nodes = np.flatnonzero(inside(both, 0.0))
    z = lattice_depths_of(((v, f) for v, f, _ in meshes), both[nodes, 0], both[nodes, 1], grid_m)
    hit = np.isfinite(z)
    out["z_nodes"], out["z"], out["z_truth"] = nodes[hit], z[hit], both[nodes[hit], 2]
    out["n_imaged"], out["n_left_only"] = len(imaged), len(left_only)
    out["colour"] = []
    if truth_texture_path is not None:
        for v, _, c in meshes:
            if c is None:
                continue
            try:
                out["colour"].append(model_colour_blocks(v, c, truth_texture_path, frame))
            except (ValueError, np.linalg.LinAlgError) as e:  # the colour figures must not cost the others
                logger.warning("evaluate: model colour blocks failed: %s", e)
    return out


def model_figures(parts: list[dict], grid_m: float = IMAGED_GRID_M, tol_m: float = 0.10) -> dict:
    """The model's figures (mesh_error's, both coverage shares as covered_share takes them, the colour figures)
    from model_part_figures of all its cells. Only the parts are needed: the imaged points may stay on the cluster
    worker that made them."""
    parts = [p for p in parts if p]
    if not parts:
        return {}
    n_imaged, n_left = parts[0]["n_imaged"], parts[0]["n_left_only"]
    figures: dict = {}
    du = np.concatenate([p["dist_unaligned"] for p in parts]) if parts else np.zeros(0)
    d = np.concatenate([p["dist"] for p in parts]) if parts else np.zeros(0)
    figures["mesh_error_unaligned_median_m"] = float(np.median(du)) if len(du) else float("nan")
    figures.update(_error_figures(d, n_imaged, grid_m))
    z, z_truth = np.full(n_imaged + n_left, np.nan), np.full(n_imaged + n_left, np.nan)
    for p in parts:
        z[p["z_nodes"]] = np.fmin(z[p["z_nodes"]], p["z"])
        z_truth[p["z_nodes"]] = p["z_truth"]
    covered = np.isfinite(z) & (np.abs(z - z_truth) < tol_m)
    figures["coverage_share"] = float(covered[:n_imaged].mean()) if n_imaged else 0.0
    figures["coverage_share_of_left_image_area"] = float(covered[n_imaged:].mean()) if n_left else 0.0
    try:
        figures.update(model_colour_figures([b for p in parts for b in p["colour"]]))
    except (ValueError, np.linalg.LinAlgError) as e:  # the colour figures must not cost the others
        logger.warning("evaluate: model colour figures failed: %s", e)
    return figures


def loop_closure_truth(rows, truth_cam, footprint_m: float, min_gap: int) -> dict:
    """Correctness of accepted closures and their coverage of the true crossovers (see the module docstring)."""
    from scipy.spatial import cKDTree

    from core.frames import invert_pose

    acc = [r for r in rows if r.accepted]
    T = truth_cam.world_T_x
    ok = []
    for r in acc:
        c = r.constraint
        true_rel = invert_pose(T[c.i]) @ T[c.j]
        err = invert_pose(true_rel) @ c.cam_i_T_cam_j
        ang = np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)))
        ok.append(np.linalg.norm(err[:3, 3]) < 0.05 and ang < 1.0)
    pos = T[:, :3, 3]
    pairs = cKDTree(pos[:, :2]).query_pairs(0.5 * footprint_m, output_type="ndarray")
    pairs = pairs[np.abs(pairs[:, 0] - pairs[:, 1]) >= min_gap] if len(pairs) else pairs
    crossover_poses = set(pairs.ravel().tolist()) if len(pairs) else set()
    partners: dict[int, set[int]] = {}
    for i, j in pairs:
        partners.setdefault(int(i), set()).add(int(j))
        partners.setdefault(int(j), set()).add(int(i))
    covered = set()
    for r, good in zip(acc, ok):
        i, j = r.constraint.i, r.constraint.j
        if good and abs(i - j) >= min_gap:
            covered.update({i, j})
    covered &= crossover_poses
    return {"closures_accepted": len(acc), "closures_correct_share": float(np.mean(ok)) if ok else float("nan"),
            "true_crossover_poses": len(crossover_poses),
            "crossover_poses_covered_share": (len(covered) / len(crossover_poses)) if crossover_poses else
            float("nan")}


def habitat_image_truth(predicted: dict[str, str], clusters: dict[str, int], labelled: set[str],
                        truth: dict[str, str]) -> dict:
    """The habitat stage's per-image figures against the true classes, by image name.

    Returns habitat_accuracy_unlabelled (share of the images that were not labelled whose predicted class is the
    true one; class names compared without case), habitat_images_scored, and habitat_cluster_ari (the adjusted Rand
    index of the K-means clusters against the true classes, over every image with a cluster)."""
    from sklearn.metrics import adjusted_rand_score

    out: dict = {}
    scored = [k for k, c in predicted.items() if c and k in truth and k not in labelled]
    if scored:
        right = [predicted[k].strip().lower() == truth[k].strip().lower() for k in scored]
        out["habitat_accuracy_unlabelled"] = float(np.mean(right))
        out["habitat_images_scored"] = len(scored)
    both = [k for k in clusters if k in truth]
    if len(both) >= 2:
        out["habitat_cluster_ari"] = float(adjusted_rand_score([truth[k] for k in both], [clusters[k] for k in both]))
    return out


def class_map_agreement(class_map_path: Path, truth_habitat_path: Path, truth_names: list[str]) -> dict:
    """Share of the class map's mapped cells (not its no-data value) whose class is the truth's there, by class name
    (the map's `classes` tag against `truth_names`, the truth raster's index -> name, compared without case); cells
    outside the truth raster are not counted."""
    from pyproj import Transformer

    from core.formats.geotiff import class_names_of

    cm = read_geotiff(class_map_path)
    names = class_names_of(cm.tags)
    band = cm.bands[0]
    rows, cols = np.nonzero(band != (cm.nodata if cm.nodata is not None else 255))
    if not len(rows) or not names:
        return {"class_map_agreement": float("nan"), "class_map_cells_compared": 0}
    xs, ys = pixel_centres(cm.transform, rows, cols)
    truth = read_geotiff(truth_habitat_path)
    tx, ty = Transformer.from_crs(cm.crs, truth.crs, always_xy=True).transform(xs, ys)
    c, r = ~truth.transform * (np.asarray(tx), np.asarray(ty))
    r, c = np.floor(r).astype(int), np.floor(c).astype(int)
    h, w = truth.bands.shape[1:]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    true_idx = truth.bands[0][r[inside], c[inside]].astype(int)
    true_name = np.array([truth_names[k].lower() if 0 <= k < len(truth_names) else "" for k in range(256)])[true_idx]
    mapped = np.array([n.lower() for n in names] + [""] * (256 - len(names)))[band[rows, cols][inside]]
    return {"class_map_agreement": float(np.mean(mapped == true_name)) if len(mapped) else float("nan"),
            "class_map_cells_compared": int(len(mapped))}
