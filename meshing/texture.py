"""Texturing: for each surface point, the best views among the overlapping images, multi-band blended.

A view's score at a surface point is cos(angle between the normal and the ray)^a (near nadir) times a falloff with
the distance from the image centre (vignetting, lens edges) times the image's relative sharpness^c (in focus); the
point takes its colour from the best-scoring view that sees it (ray-cast visibility against the fused surface), and
labels are blended with `meshing.blend.MultibandBlender` across seams. The same colouring serves the texture atlas
(texels of an xatlas parametrisation), the vertex colours of the PLY and the orthomosaic (ground pixels).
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
        # a uint8 image (what the stages' loader gives) as it is: the float round trip took 15 ms a full-size view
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
        # the channels' mean, by OpenCV: numpy's mean over a last axis of 3 takes 7x longer on a 1360x1024 image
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
        # a view; converting all of a 1360x1024 view took 15 ms a pass): every bilinear tap stays inside the crop,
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
                   blend_levels: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour a 2D grid of surface points (texels or ground pixels) from the best views, multi-band blended.

    Args:
        points, normals: (H, W, 3) world; NaN points are empty.
        blend_levels: pyramid levels (default cfg.blend_levels; 1 = hard seams, for comparison).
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
        uv, z = project(np.where(ok[:, None], p, 0.0), view)
        w, h = view.image_size
        ok &= (z > 0.05) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        col = np.zeros((len(p), 3), np.float32)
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
    is used; it has no chart seams and is instant. Otherwise xatlas (seconds per 10k faces) cuts charts.
    """
    v = vertices[triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area2 = np.linalg.norm(fn, axis=1)
    area = float(area2.sum() / 2)
    texel = cfg.texture_texel_m
    # Coarsen the texel until the atlas fits the largest size
    while area / texel**2 / 0.6 > cfg.texture_max_atlas_px**2:
        texel *= 1.25
    steep = np.abs(fn[:, 2]) < np.cos(np.deg2rad(70)) * np.maximum(area2, 1e-20)
    steep_frac = float(area2[steep].sum() / max(area2.sum(), 1e-20))
    method = cfg.texture_parametrization
    if method == "auto":
        method = "planar" if steep_frac <= cfg.texture_steep_area_max else "xatlas"
    if method == "planar":
        lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
        pad = 2
        while max(hi - lo) / texel + 2 * pad > cfg.texture_max_atlas_px:
            texel *= 1.25
        uv_px = np.stack([(vertices[:, 1] - lo[1]) / texel + pad, (hi[0] - vertices[:, 0]) / texel + pad], axis=1)
        size = int(np.ceil(max(hi - lo) / texel)) + 2 * pad + 1
        return np.arange(len(vertices)), np.asarray(triangles, np.int64), uv_px, size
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
    rgb, valid, _ = colour_surface(points, normals, views, cfg, scene)
    # Bleed colours into the gutters so that bilinear/mipmapped lookups at chart edges do not fetch black
    rgb = fill_invalid(rgb, valid)
    atlas = np.clip(rgb, 0, 255).round().astype(np.uint8)
    uv = np.stack([uv_px[:, 0] / size, 1.0 - uv_px[:, 1] / size], axis=1)
    return TexturedMesh(V, tris.astype(np.int32), uv, atlas, valid)
