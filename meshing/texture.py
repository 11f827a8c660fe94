"""Texturing: for each surface point, the best views among the overlapping images, multi-band blended.

A view's score at a surface point is cos(angle between the normal and the ray)^a (near nadir) times a falloff with
the distance from the image centre (vignetting, lens edges) times the image's relative sharpness^c (in focus); the
point takes its colour from the best-scoring view that sees it (ray-cast visibility against the fused surface), and
labels are blended with `meshing.blend.MultibandBlender` across seams. The same colouring serves the texture atlas
(texels of an atlas parametrisation), the vertex colours of the PLY and the orthomosaic (ground pixels).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from meshing.blend import MultibandBlender, fill_invalid
from meshing.config import MeshConfig

logger = logging.getLogger(__name__)


@dataclass
class View:
    """One image for texturing. Give `image`, or `loader` (a picklable callable returning it) to load it on first
    use: a cell's views are then read once each however many passes use them, and held as uint8 (a quarter of
    float32's memory; the products are 8-bit colour anyway)."""

    K: np.ndarray  # (3, 3) at the image's resolution
    dist: np.ndarray  # (5,) k1 k2 p1 p2 k3 (OpenCV)
    world_T_cam: np.ndarray  # (4, 4) left camera pose
    image_size: tuple[int, int]  # (w, h) px
    image: np.ndarray | None = None  # (h, w, 3) RGB (uint8 or float), colour-corrected, at the resolution of K
    loader: Callable[[], np.ndarray] | None = None
    sharpness: float = 1.0  # relative sharpness (1 = typical)

    def pixels(self) -> np.ndarray:
        if self.image is not None:
            return self.image
        if self.loader is None:
            raise ValueError("View has neither image nor loader")
        img = np.asarray(self.loader())
        # a uint8 image (what the stages' loader gives) as it is: a float round trip would cost a pass per view
        self.image = img if img.dtype == np.uint8 else np.clip(img.astype(np.float32), 0, 255).round().astype(np.uint8)
        return self.image

    def release(self) -> None:
        """Forget a loaded image (keeps one given directly)."""
        if self.loader is not None:
            self.image = None


def image_sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (focus measure, Pech-Pacheco et al. 2000)."""
    import cv2

    img = np.asarray(image, np.float32)
    if img.ndim == 3:
        # the channels' mean, by OpenCV: numpy's mean over a short last axis is much slower (docs/performance.md)
        img = cv2.transform(img, np.full((1, img.shape[2]), 1.0 / img.shape[2], np.float32))
    return float(cv2.Laplacian(img, cv2.CV_32F).var())


def normalise_sharpness(views: list[View]) -> None:
    """Divide each view's sharpness by the median (in place) so that 1 is a typical image."""
    if not views:
        return
    med = float(np.median([v.sharpness for v in views])) or 1.0
    for v in views:
        v.sharpness = v.sharpness / med


def select_views(footprints_ne: list[np.ndarray], centres_ne: np.ndarray, bounds: tuple[float, float, float, float],
                 n_max: int, step_m: float = 0.1, depth: int = 2) -> list[int]:
    """Indices of at most n_max views for texturing a cell: greedily those that cover most of its still uncovered
    area (each point wanted in `depth` views, for the score to have a choice), then the rest nearest the centre.

    Taking the views nearest the cell centre alone leaves the corners of a cell crossed by several track lines to
    views that were never chosen, and their texels unseen.

    Args:
        footprints_ne: per view, the (K, 2) north/east polygon of its imaged ground (convex hull of its pair mesh).
        centres_ne: (N, 2) each view's camera north/east (ties and the fill go to the nearest the centre).
        bounds: (north_min, east_min, north_max, east_max) of the area to cover.
    """
    from matplotlib.path import Path as MplPath

    n = len(footprints_ne)
    if n <= n_max:
        return list(range(n))
    x0, y0, x1, y1 = bounds
    gx, gy = np.meshgrid(np.arange(x0 + step_m / 2, x1, step_m), np.arange(y0 + step_m / 2, y1, step_m))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    cover = np.zeros((n, len(pts)), bool)
    for k, poly in enumerate(footprints_ne):
        if len(poly) >= 3:
            cover[k] = MplPath(np.asarray(poly, float)).contains_points(pts)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    dist = np.linalg.norm(np.asarray(centres_ne, float) - centre, axis=1)
    need = np.full(len(pts), depth)
    free = np.ones(n, bool)
    chosen: list[int] = []
    while len(chosen) < n_max:
        # A point's first view counts before anyone's second: no ground left unseen while views are spare
        first, more = need == depth, (need > 0) & (need < depth)
        gain = np.where(free, cover[:, first].sum(axis=1) * (len(pts) + 1) + cover[:, more].sum(axis=1), -1)
        if gain.max() <= 0:
            break
        best = np.flatnonzero(gain == gain.max())
        k = int(best[np.argmin(dist[best])])
        chosen.append(k)
        free[k] = False
        need[cover[k]] -= 1
    for k in np.argsort(dist, kind="stable"):
        if len(chosen) >= n_max:
            break
        if free[k]:
            chosen.append(int(k))
            free[k] = False
    return sorted(chosen)


def project(points_world: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points in the view (OpenCV distortion model) and their depth (N,)."""
    cam_T_world = np.linalg.inv(view.world_T_cam)
    p = points_world @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[:, 0] / z, p[:, 1] / z
    k1, k2, p1, p2, k3 = (list(np.ravel(view.dist)) + [0.0] * 5)[:5]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = view.K
    uv = np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)
    return uv, z


def view_scores(points: np.ndarray, normals: np.ndarray, view: View, cfg: MeshConfig,
                scene=None) -> tuple[np.ndarray, np.ndarray]:
    """Score (N,) of the view at each surface point (0 where unseen) and the pixel coordinates (N, 2).

    Args:
        points, normals: (N, 3) world; normal orientation does not matter.
        scene: RaycastingScene of the surface for occlusion tests (None: no occlusion test).
    """
    w, h = view.image_size
    uv, z = project(points, view)
    C = view.world_T_cam[:3, 3]
    ray = points - C
    dist = np.linalg.norm(ray, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cosang = np.abs(np.einsum("ij,ij->i", normals, ray)) / np.maximum(dist * np.linalg.norm(normals, axis=1), 1e-12)
        inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    inside &= np.isfinite(cosang)
    score = np.zeros(len(points))
    if not np.any(inside):
        return score, uv
    if scene is not None:
        import open3d as o3d

        idx = np.flatnonzero(inside)
        rays = np.concatenate([np.broadcast_to(C, (len(idx), 3)), ray[idx]], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        # Visible when nothing is hit more than 1 cm before the point
        visible = t >= 1.0 - 0.01 / np.maximum(dist[idx], 1e-6)
        inside[idx[~visible]] = False
    K = view.K
    r2 = ((uv[:, 0] - K[0, 2]) / (w / 2)) ** 2 + ((uv[:, 1] - K[1, 2]) / (h / 2)) ** 2
    centre = np.clip(1.0 - cfg.view_centre_weight * 0.5 * r2, 0.02, 1.0)
    s = np.power(np.clip(cosang, 1e-3, 1.0), cfg.view_nadir_weight) * centre \
        * max(view.sharpness, 1e-3) ** cfg.view_focus_weight
    score[inside] = s[inside]
    return score, uv


def footprint_mask(points: np.ndarray, view: View) -> np.ndarray:
    """Cheap conservative pre-test: points within the horizontal radius that the view's field of view covers at
    their depth below the camera (plus 20 %)."""
    C = view.world_T_cam[:3, 3]
    w, h = view.image_size
    half_diag = np.hypot(w, h) / 2 / min(view.K[0, 0], view.K[1, 1])
    dz = np.abs(points[:, 2] - C[2])
    r2 = (points[:, 0] - C[0]) ** 2 + (points[:, 1] - C[1]) ** 2
    return r2 <= (1.2 * half_diag * dz + 0.05) ** 2


def sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear colours (N, C) float32 at pixel coordinates uv (N, 2)."""
    import cv2

    n = len(uv)
    if n == 0:
        return np.zeros((0, image.shape[2] if image.ndim == 3 else 1), np.float32)
    img = np.asarray(image)
    uv = np.asarray(uv, float)
    if img.dtype != np.float32 and np.isfinite(uv).all():
        # only the part of the image that the samples touch becomes float32 (a cell's samples cover a fraction of
        # a view, and converting all of it is a full pass over the image): every bilinear tap stays inside the crop,
        # and the crop meets the image's own border wherever the samples reach past it
        h, w = img.shape[:2]
        c0, r0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, [w - 1, h - 1])
        c1, r1 = np.maximum(np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 2, [w, h]), [c0 + 1, r0 + 1])
        img, uv = img[r0:r1, c0:c1], uv - np.array([c0, r0], float)
    width = 4096
    pad = (-n) % width
    mx = np.pad(np.nan_to_num(uv[:, 0], nan=-10).astype(np.float32), (0, pad)).reshape(-1, width)
    my = np.pad(np.nan_to_num(uv[:, 1], nan=-10).astype(np.float32), (0, pad)).reshape(-1, width)
    img = np.asarray(img, np.float32)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, img.shape[2] if img.ndim == 3 else 1)[:n]


def best_view_labels(points: np.ndarray, normals: np.ndarray, views: list[View], cfg: MeshConfig,
                     scene=None) -> np.ndarray:
    """Index of the best-scoring view at each point of an (H, W, 3) grid (-1: empty point or no view sees it)."""
    H, W = points.shape[:2]
    flat_p = points.reshape(-1, 3)
    has = np.all(np.isfinite(flat_p), axis=1)
    idx = np.flatnonzero(has)
    best = np.zeros(len(idx))
    label = np.full(len(idx), -1, np.int64)
    P, N = flat_p[idx], normals.reshape(-1, 3)[idx]
    for k, view in enumerate(views):
        near = np.flatnonzero(footprint_mask(P, view))
        if len(near) == 0:
            continue
        s, _ = view_scores(P[near], N[near], view, cfg, scene)
        better = s > best[near]
        best[near[better]] = s[better]
        label[near[better]] = k
    labels = np.full(H * W, -1, np.int64)
    labels[idx] = label
    return labels.reshape(H, W)


def colour_surface(points: np.ndarray, normals: np.ndarray, views: list[View], cfg: MeshConfig, scene=None,
                   blend_levels: int | None = None, scattered: bool = False) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
    """Colour a 2D grid of surface points (texels or ground pixels) from the best views, multi-band blended.

    Args:
        points, normals: (H, W, 3) world; NaN points are empty.
        blend_levels: pyramid levels (default cfg.blend_levels; 1 = hard seams, for comparison).
        scattered: a view's points may lie all over the grid (a packed chart atlas, where the bounding box of a
            view's texels is the whole atlas): its colours are sampled only within the blend margin of its texels.
    Returns:
        rgb (H, W, 3) float32, valid (H, W) bool, labels (H, W) int (-1 = no view).
    """
    H, W = points.shape[:2]
    levels = cfg.blend_levels if blend_levels is None else blend_levels
    has = np.all(np.isfinite(points), axis=2)
    step = max(1, int(cfg.view_label_step))
    if step == 1:
        labels = best_view_labels(points, normals, views, cfg, scene)
    else:
        # The best view changes slowly over the surface: choose it on every step-th point (step^2 fewer ray casts),
        # spread the choice over the block, and choose per point only where the block's sample point was empty
        coarse = best_view_labels(points[::step, ::step], normals[::step, ::step], views, cfg, scene)
        labels = np.repeat(np.repeat(coarse, step, axis=0), step, axis=1)[:H, :W]
        labels = np.where(has, labels, -1)
        miss = has & (labels < 0)
        if miss.any():
            labels[miss] = best_view_labels(points[miss][None], normals[miss][None], views, cfg, scene)[0]
    blender = MultibandBlender((H, W), 3, levels)
    margin = 2 ** levels * 2
    for k, view in enumerate(views):
        rows, cols = np.nonzero(labels == k)
        if len(rows) == 0:
            continue
        image = view.pixels()
        r0, r1 = max(0, rows.min() - margin), min(H, rows.max() + 1 + margin)
        c0, c1 = max(0, cols.min() - margin), min(W, cols.max() + 1 + margin)
        p = points[r0:r1, c0:c1].reshape(-1, 3)
        ok = np.all(np.isfinite(p), axis=1)
        w, h = view.image_size
        col = np.zeros((len(p), 3), np.float32)
        if scattered:
            import cv2

            # only the surface points within the blend margin of the view's texels are projected
            near = cv2.dilate((labels[r0:r1, c0:c1] == k).astype(np.uint8), np.ones((2 * margin + 1,) * 2, np.uint8))
            idx = np.flatnonzero(ok & (near.ravel() > 0))
            ok[:] = False
            uv, z = project(p[idx], view)
            inside = (z > 0.05) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) \
                & (uv[:, 1] <= h - 0.5)
            ok[idx[inside]] = True
            col[idx[inside]] = sample(image, uv[inside])[:, :3]
        else:
            uv, z = project(np.where(ok[:, None], p, 0.0), view)
            ok &= (z > 0.05) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
            col[ok] = sample(image, uv[ok])[:, :3]
        shape = (r1 - r0, c1 - c0)
        blender.add(col.reshape(shape + (3,)), (labels[r0:r1, c0:c1] == k).astype(np.float32), ok.reshape(shape),
                    offset=(r0, c0))
    rgb, valid = blender.result()
    valid &= labels >= 0
    return rgb, valid, labels


def vertex_colours(vertices: np.ndarray, normals: np.ndarray, views: list[View], cfg: MeshConfig,
                   scene=None, sharpen: float = 4.0) -> np.ndarray:
    """Per-vertex RGB uint8 (N, 3): the score^sharpen-weighted mean of the views that see each vertex."""
    acc = np.zeros((len(vertices), 3))
    wsum = np.zeros(len(vertices))
    for view in views:
        near = np.flatnonzero(footprint_mask(vertices, view))
        if len(near) == 0:
            continue
        s, uv = view_scores(vertices[near], normals[near], view, cfg, scene)
        ok = near[s > 0]
        if len(ok) == 0:
            continue
        uv = uv[s > 0]
        wgt = s[s > 0] ** sharpen
        acc[ok] += sample(view.pixels(), uv)[:, :3] * wgt[:, None]
        wsum[ok] += wgt
    out = np.where(wsum[:, None] > 0, acc / np.maximum(wsum, 1e-12)[:, None], 0.0)
    return np.clip(out, 0, 255).round().astype(np.uint8)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N, 3), unit length (zero for unused vertices)."""
    v = vertices[triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    vn = np.zeros_like(vertices, dtype=float)
    for k in range(3):
        np.add.at(vn, triangles[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.where(n > 0, vn / np.maximum(n, 1e-20), 0.0)


@dataclass
class TexturedMesh:
    vertices: np.ndarray  # (N, 3) world, atlas-split (a vertex per chart corner)
    triangles: np.ndarray  # (M, 3)
    uv: np.ndarray  # (N, 2) in [0, 1], OBJ/trimesh convention (v up)
    atlas: np.ndarray  # (H, W, 3) uint8
    valid: np.ndarray | None = None  # (H, W) bool: texels that a view saw (the rest is bled gutter or unseen)


def parametrize(vertices: np.ndarray, triangles: np.ndarray, cfg: MeshConfig) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray, int]:
    """Atlas coordinates: (vmapping, triangles, uv_px (N, 2) in atlas pixels with y down, atlas size).

    A seafloor cell is nearly a height field: unless more than cfg.texture_steep_area_max of its area is steeper
    than 70 deg (overhangs, walls), a top-down planar chart (the cell's own ortho view: columns east, rows south)
    is used; it has no chart seams and is instant. Otherwise axis-projected charts (`chart_parametrize`, in time
    linear in the faces) or, with texture_parametrization "xatlas", xatlas's chart search, whose time is unbounded
    on steep cells and holds the GIL (docs/meshing.md, "Steep cells").
    """
    v = vertices[triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area2 = np.linalg.norm(fn, axis=1)
    area = float(area2.sum() / 2)
    texel = cfg.texture_texel_m
    # Coarsen the texel until the atlas fits the largest size
    while area / texel**2 / 0.6 > cfg.texture_max_atlas_px**2:
        texel *= 1.25
    method = cfg.texture_parametrization
    if method == "auto":
        steep = np.abs(fn[:, 2]) < np.cos(np.deg2rad(70)) * np.maximum(area2, 1e-20)
        steep_frac = float(area2[steep].sum() / max(area2.sum(), 1e-20))
        method = "planar" if steep_frac <= cfg.texture_steep_area_max else "charts"
    if method == "planar":
        lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
        pad = 2
        while max(hi - lo) / texel + 2 * pad > cfg.texture_max_atlas_px:
            texel *= 1.25
        uv_px = np.stack([(vertices[:, 1] - lo[1]) / texel + pad, (hi[0] - vertices[:, 0]) / texel + pad], axis=1)
        size = int(np.ceil(max(hi - lo) / texel)) + 2 * pad + 1
        return np.arange(len(vertices)), np.asarray(triangles, np.int64), uv_px, size
    if method == "charts":
        return chart_parametrize(vertices, triangles, texel, cfg.texture_max_atlas_px)
    if method != "xatlas":
        raise ValueError(f"mesh.texture_parametrization = {method!r}: expected auto, planar, charts or xatlas")
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(triangles, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = 0
    pack.texels_per_unit = 1.0 / texel
    pack.padding = 2
    pack.bilinear = True
    atlas.generate(pack_options=pack)
    vmapping, indices, uvs = atlas[0]
    size = max(atlas.width, atlas.height)
    return vmapping.astype(np.int64), indices.astype(np.int64), uvs * np.array([atlas.width, atlas.height]), size


# Chart classes: the axis (0 north, 1 east, 2 down) a face is projected along, twice (normal towards - or +)
_CHART_UV_AXES = ((1, 2), (0, 2), (1, 0))  # the two atlas axes per projection axis (top-down: east, north)


def chart_classes(vertices: np.ndarray, triangles: np.ndarray, smooth_passes: int = 2) -> np.ndarray:
    """Per face the projection class 2 * axis + (normal component > 0): the dominant axis of the face normal after
    `smooth_passes` rounds of face -> vertex -> face averaging (a fused wall's noisy normals would otherwise cut it
    into confetti charts), or of its own normal where that one is within 72.5 deg of the plane (the smoothed class
    would squash or fold the face in its projection)."""
    F = np.asarray(triangles, np.int64)
    v = vertices[F]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # area-weighted
    s = fn.copy()
    for _ in range(smooth_passes):
        vn = np.zeros((len(vertices), 3))
        for k in range(3):
            vn += np.stack([np.bincount(F[:, k], s[:, c], len(vertices)) for c in range(3)], axis=1)
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-20)
        s = vn[F].sum(axis=1)
    def classify(n: np.ndarray) -> np.ndarray:
        axis = np.argmax(np.abs(n), axis=1)
        return 2 * axis + (n[np.arange(len(n)), axis] > 0)
    cls = classify(s)
    unit = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    along = unit[np.arange(len(F)), cls // 2] * np.where(cls % 2 == 1, 1.0, -1.0)
    own = along < 0.3
    cls[own] = classify(unit[own])
    return cls


def _face_adjacency(triangles: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b) of faces that share an edge (every pair of faces around a non-manifold edge in a chain)."""
    F = np.asarray(triangles, np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    face = np.tile(np.arange(len(F)), 3)
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    same = np.flatnonzero(key[1:] == key[:-1])
    return face[same], face[same + 1]


def _face_ids(uv_px: np.ndarray, tris: np.ndarray, size: int, reverse: bool = False) -> np.ndarray:
    """(size, size) int32 index of the face drawn last at each texel (-1: none), faces drawn as `rasterize_atlas`
    draws them (OpenCV's fill, which also takes the texels that a face's edges touch), in order or reversed."""
    import cv2

    face_id = np.full((size, size), -1, np.int32)
    pts = np.round((uv_px - 0.5) * 16).astype(np.int32)[tris]
    fill = cv2.fillConvexPoly
    order = range(len(tris) - 1, -1, -1) if reverse else range(len(tris))
    for f in order:
        fill(face_id, pts[f], f, cv2.LINE_8, 4)
    return face_id


def _regrow(chart: np.ndarray, bad: np.ndarray, pairs: tuple[np.ndarray, np.ndarray], uv_px: np.ndarray,
            tris: np.ndarray, size: int, centre: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Charts whose projection meets itself (a ledge above the floor it joins through a ramp) regrown greedily from
    their first face over the surface: a face joins the chart being grown unless a face already in it that is not
    its surface neighbour (centres further apart than their `reach`es) owns a texel within three of the face's
    box (a lookup one texel off, and the rasteriser's edge texels); the faces left out seed the next chart. Only
    such charts (rare) go through this loop."""
    chart = chart.copy()
    next_id = int(chart.max()) + 1
    in_bad = np.isin(chart, bad)
    pa, pb = pairs
    keep = in_bad[pa] & (chart[pa] == chart[pb])
    nbrs: dict[int, list[int]] = {}
    for a, b in zip(pa[keep].tolist(), pb[keep].tolist()):
        nbrs.setdefault(a, []).append(b)
        nbrs.setdefault(b, []).append(a)
    corners = uv_px[tris]  # (M, 3, 2) x, y
    lo = np.floor(corners.min(axis=1)).astype(np.int64)
    hi = np.floor(corners.max(axis=1)).astype(np.int64)
    mid = np.floor(corners.mean(axis=1)).astype(np.int64)
    owner = np.full((size, size), -1, np.int64)
    for c in bad.tolist():
        faces = np.flatnonzero(chart == c)
        todo = set(faces.tolist())
        (x0, y0), (x1, y1) = lo[faces].min(axis=0) - 4, hi[faces].max(axis=0) + 5
        x0, y0 = max(x0, 0), max(y0, 0)
        cid = c
        while todo:
            owner[y0:y1, x0:x1] = -1
            seed = min(todo)
            queue, seen = [seed], {seed}
            while queue:
                f = queue.pop()
                block = owner[max(lo[f, 1] - 3, 0):hi[f, 1] + 4, max(lo[f, 0] - 3, 0):hi[f, 0] + 4]
                ids = np.unique(block[block >= 0])
                if len(ids) and np.any(((centre[ids] - centre[f]) ** 2).sum(axis=1) > (reach[ids] + reach[f]) ** 2):
                    continue
                # the face's own texels: those whose centres it covers, or its centre's when it is sub-texel
                sub = owner[lo[f, 1]:hi[f, 1] + 1, lo[f, 0]:hi[f, 0] + 1]
                sub[sub < 0] = f
                owner[mid[f, 1], mid[f, 0]] = f
                chart[f] = cid
                todo.discard(f)
                for g in nbrs.get(f, ()):
                    if g in todo and g not in seen:
                        seen.add(g)
                        queue.append(g)
            cid = next_id
            next_id += 1
    return chart


def _chart_layout(vertices: np.ndarray, F: np.ndarray, cls: np.ndarray, chart: np.ndarray, texel: float, pad: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(vmapping, triangles, uv_px, size) of charts projected along their class's axis and shelf-packed."""
    M, N = len(F), len(vertices)
    # a vertex per (chart, vertex); its chart's projection in texels
    uniq, inv = np.unique((chart[:, None] * N + F).ravel(), return_inverse=True)
    vmap, vchart = uniq % N, uniq // N
    tris = inv.reshape(M, 3)
    vcls = np.zeros(len(uniq), np.int64)
    vcls[tris.ravel()] = np.repeat(cls, 3)
    axes = np.array(_CHART_UV_AXES)[vcls // 2]
    P = vertices[vmap]
    k = np.arange(len(P))
    uv = np.stack([P[k, axes[:, 0]], P[k, axes[:, 1]]], axis=1) / texel
    n_chart = int(chart.max()) + 1
    lo = np.full((n_chart, 2), np.inf)
    hi = np.full((n_chart, 2), -np.inf)
    np.minimum.at(lo, vchart, uv)
    np.maximum.at(hi, vchart, uv)
    ext = np.ceil(np.maximum(hi - lo, 0)).astype(np.int64) + 2 * pad + 1
    size, offset, rotated = _shelf_pack(np.maximum(ext, 1))
    ul = uv - lo[vchart] + pad
    # charts taller than wide are turned (axes swapped, a mirror, which a texture does not mind) so shelves fill
    rot = rotated[vchart]
    ul[rot] = ul[rot][:, ::-1]
    return vmap.astype(np.int64), tris.astype(np.int64), ul + offset[vchart], int(size)


def chart_parametrize(vertices: np.ndarray, triangles: np.ndarray, texel_m: float, max_atlas_px: int,
                      pad: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Atlas of axis-projected charts, in time linear in the faces (vectorised, plus two rasterisations of the
    faces; only charts that meet themselves take a Python loop): each face goes to one of six classes by the
    dominant axis of its (smoothed) normal, top-down for the near-horizontal part and along north/east for walls,
    each sign apart (an overhang's ceiling is not its floor); charts are the edge-connected components of a class,
    each projected orthographically on its plane (texels stretch by at most 1/cos 54.7 = 1.7 on a face at 45 deg
    to two axes) and shelf-packed in texel units with `pad` texels of gutter around each. A chart whose projection
    covers or touches itself (two faces that are not surface neighbours on one texel) is regrown in pieces. The
    texel is coarsened by 1.25 until the square atlas fits max_atlas_px.

    Returns what `parametrize` returns: (vmapping, triangles, uv_px (N, 2) with y down, atlas size).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = np.asarray(triangles, np.int64)
    M = len(F)
    if M == 0:
        return np.zeros(0, np.int64), F.reshape(0, 3), np.zeros((0, 2)), 1
    cls = chart_classes(vertices, F)
    pairs = _face_adjacency(F, len(vertices))
    same = cls[pairs[0]] == cls[pairs[1]]
    g = coo_matrix((np.ones(int(same.sum())), (pairs[0][same], pairs[1][same])), shape=(M, M))
    _, chart = connected_components(g, directed=False)
    chart = chart.astype(np.int64)
    centre = vertices[F].mean(axis=1)
    radius = np.linalg.norm(vertices[F] - centre[:, None], axis=2).max(axis=1)
    texel = float(texel_m)
    regrown: set[int] = set()
    while True:
        vmap, tris, uv_px, size = _chart_layout(vertices, F, cls, chart, texel, pad)
        if size > max_atlas_px:
            texel *= 1.25
            continue
        # Faces drawn first and last on a texel: where they are not surface neighbours, their chart meets itself.
        # Surface neighbours: centres within their radii plus three texels of stretched (1 / 0.3) surface each
        reach = radius + 10 * texel
        a, b = _face_ids(uv_px, tris, size).ravel(), _face_ids(uv_px, tris, size, reverse=True).ravel()
        two = np.flatnonzero((a != b) & (a >= 0))
        fa, fb = a[two], b[two]
        far = ((centre[fa] - centre[fb]) ** 2).sum(axis=1) > (reach[fa] + reach[fb]) ** 2
        bad = np.setdiff1d(np.unique(chart[fa[far]]), list(regrown))
        if len(bad) == 0:
            break
        logger.debug("chart atlas: %d of %d charts meet themselves at %.4f m texels; regrown", len(bad),
                     int(chart.max()) + 1, texel)
        regrown.update(bad.tolist())
        chart = _regrow(chart, bad, pairs, uv_px, tris, size, centre, reach)
    logger.debug("chart atlas: %d faces, %d charts, %d px at %.4f m texels", M, int(chart.max()) + 1, size, texel)
    return vmap, tris, uv_px, size


def _shelf_pack(ext: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """Square atlas edge, (n, 2) top-left offsets (x, y) and whether each box was turned, for boxes ext (n, 2)
    (width, height): shelves left to right, tallest first, the edge grown until the shelves fit."""
    rotated = ext[:, 1] > ext[:, 0]
    w = np.where(rotated, ext[:, 1], ext[:, 0])
    h = np.where(rotated, ext[:, 0], ext[:, 1])
    order = np.argsort(-h, kind="stable")
    ws, hs = w[order].tolist(), h[order].tolist()
    edge = int(max(max(ws), np.ceil(np.sqrt(float((w * h).sum())))))
    while True:
        xs, ys = np.zeros(len(ws), np.int64), np.zeros(len(ws), np.int64)
        x = y = shelf = 0
        for k, (bw, bh) in enumerate(zip(ws, hs)):
            if x + bw > edge:
                y += shelf
                x = shelf = 0
            xs[k], ys[k] = x, y
            x += bw
            shelf = max(shelf, bh)
        height = y + shelf
        if height <= edge:
            break
        edge = max(edge + 1, min(int(np.ceil(np.sqrt(edge * height))), int(edge * 1.02)))
    offset = np.zeros((len(ext), 2))
    offset[order, 0], offset[order, 1] = xs, ys
    return edge, offset, rotated


def rasterize_atlas(vertices: np.ndarray, triangles: np.ndarray, uv_px: np.ndarray,
                    size: int) -> tuple[np.ndarray, np.ndarray]:
    """World points and face normals (size, size, 3) at the texel centres covered by each triangle (NaN elsewhere)."""
    import cv2

    face_id = np.full((size, size), -1, np.int32)
    shift = 4
    pts = np.round((uv_px - 0.5) * (1 << shift)).astype(np.int32)
    # the polygons gathered in one fancy index rather than one per triangle
    fill = cv2.fillConvexPoly
    for f, poly in enumerate(pts[triangles]):
        fill(face_id, poly, f, cv2.LINE_8, shift)
    rows, cols = np.nonzero(face_id >= 0)
    fid = face_id[rows, cols]
    t = triangles[fid]
    a, b, c = uv_px[t[:, 0]], uv_px[t[:, 1]], uv_px[t[:, 2]]
    p = np.stack([cols + 0.5, rows + 0.5], axis=1)
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    # Texels a little outside their triangle (edge rasterisation) are clamped onto it
    l1, l2 = np.clip(l1, 0, 1), np.clip(l2, 0, 1)
    s = np.maximum(l1 + l2, 1e-12)
    l1, l2 = np.where(s > 1, l1 / s, l1), np.where(s > 1, l2 / s, l2)
    l0 = 1 - l1 - l2
    P = vertices[t[:, 0]] * l0[:, None] + vertices[t[:, 1]] * l1[:, None] + vertices[t[:, 2]] * l2[:, None]
    fv = vertices[triangles]
    fn = np.cross(fv[:, 1] - fv[:, 0], fv[:, 2] - fv[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    points = np.full((size, size, 3), np.nan)
    normals = np.zeros((size, size, 3))
    points[rows, cols] = P
    normals[rows, cols] = fn[fid]
    return points, normals


def texture_mesh(vertices: np.ndarray, triangles: np.ndarray, views: list[View], cfg: MeshConfig,
                 scene=None) -> TexturedMesh:
    """Atlas-parametrise a mesh and fill the atlas from the views (best view per texel, multi-band blended)."""
    vmapping, tris, uv_px, size = parametrize(vertices, triangles, cfg)
    V = vertices[vmapping]
    points, normals = rasterize_atlas(V, tris, uv_px, size)
    # a vertex per chart corner: more vertices than the mesh's means charts, packed, with views' texels scattered
    rgb, valid, _ = colour_surface(points, normals, views, cfg, scene, scattered=len(V) > len(vertices))
    # Bleed colours into the gutters so that bilinear/mipmapped lookups at chart edges do not fetch black
    rgb = fill_invalid(rgb, valid)
    atlas = np.clip(rgb, 0, 255).round().astype(np.uint8)
    uv = np.stack([uv_px[:, 0] / size, 1.0 - uv_px[:, 1] / size], axis=1)
    return TexturedMesh(V, tris.astype(np.int32), uv, atlas, valid)
