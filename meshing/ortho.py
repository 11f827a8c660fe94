"""True orthomosaic and bathymetry from the fused surface, the images and their poses.

The map grid is north-up in the output CRS (UTM of the dive origin by default). Each pixel centre is taken back to
the local NED frame, dropped vertically onto the fused surface (ray cast), and coloured from the best views that see
that surface point (`meshing.texture.colour_surface`: near nadir, near the image centre, in focus, occlusions
tested), multi-band blended; so relief is placed where it is (a true ortho), not where a single image saw it.
By default (`MeshConfig.ortho_source = "atlas"`) the pixel is dropped onto its cell's textured mesh (LOD 1) instead
and reads the atlas there, which the texture stage filled by exactly that choice and blend: the same map without
choosing and blending the views a second time.
Bathymetry is the surface depth (NED z, m) with, per pixel, the spread of the per-pair surfaces about it and the
number of pairs that observed it. Everything runs tile by tile, so memory does not grow with the map size.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from meshing.config import MeshConfig
from meshing.raycast import cast_down
from meshing.texture import View, colour_surface, sample
from core.geo import LocalFrame

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapGrid:
    """A north-up raster grid in a projected CRS: pixel (row, col) centre at (x0 + (col+.5) res, y0 - (row+.5) res)."""

    x0: float  # west edge, CRS x (easting)
    y0: float  # north edge, CRS y (northing)
    resolution_m: float
    width: int
    height: int
    epsg: int

    @property
    def transform(self):
        from rasterio.transform import from_origin

        return from_origin(self.x0, self.y0, self.resolution_m, self.resolution_m)

    def pixel_to_crs(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.resolution_m
        return self.x0 + (np.asarray(cols) + 0.5) * r, self.y0 - (np.asarray(rows) + 0.5) * r

    def local_ne(self, frame: LocalFrame, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local north/east (m) of pixel centres."""
        from pyproj import Transformer

        x, y = self.pixel_to_crs(rows, cols)
        t = Transformer.from_crs(f"EPSG:{self.epsg}", frame.proj4, always_xy=True)
        e, n = t.transform(x, y)
        return np.asarray(n), np.asarray(e)

    def local_ne_block(self, frame: LocalFrame, rows: slice, cols: slice,
                       step_px: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """local_ne of the block np.mgrid[rows, cols], (h, w) each: exact on every step_px-th row and column (and
        the last), bilinear in between: pyproj on every pixel of a tile was a large share of the ortho stage, and
        over step_px * 5 mm the CRS-to-local map is linear to far below a micrometre."""
        r = np.arange(rows.start, rows.stop)
        c = np.arange(cols.start, cols.stop)
        rn = np.unique(np.r_[r[::step_px], r[-1:]])
        cn = np.unique(np.r_[c[::step_px], c[-1:]])
        nn, en = self.local_ne(frame, *np.meshgrid(rn, cn, indexing="ij"))

        def weights(x: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            k = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, max(len(nodes) - 2, 0))
            span = np.diff(nodes)[k] if len(nodes) > 1 else np.ones(len(x))
            return k, (x - nodes[k]) / span

        i, fr = weights(r, rn)
        j, fc = weights(c, cn)
        i1, j1 = np.minimum(i + 1, len(rn) - 1), np.minimum(j + 1, len(cn) - 1)
        fr, fc = fr[:, None], fc[None, :]

        def bilinear(v: np.ndarray) -> np.ndarray:
            return ((1 - fr) * ((1 - fc) * v[i][:, j] + fc * v[i][:, j1])
                    + fr * ((1 - fc) * v[i1][:, j] + fc * v[i1][:, j1]))

        return bilinear(nn), bilinear(en)


def make_grid(bounds_ne: tuple[float, float, float, float], resolution_m: float, frame: LocalFrame,
              epsg: int | None = None) -> MapGrid:
    """The grid covering the local box (north_min, east_min, north_max, east_max), snapped to whole pixels."""
    n0, e0, n1, e1 = bounds_ne
    nn = np.array([n0, n0, n1, n1])
    ee = np.array([e0, e1, e0, e1])
    epsg = epsg or frame.utm_epsg()
    x, y = frame.to_crs(nn, ee, epsg)
    r = resolution_m
    x0, x1 = np.floor(x.min() / r) * r, np.ceil(x.max() / r) * r
    y0, y1 = np.floor(y.min() / r) * r, np.ceil(y.max() / r) * r
    return MapGrid(float(x0), float(y1), r, int(round((x1 - x0) / r)), int(round((y1 - y0) / r)), int(epsg))


def surface_points(scene, north: np.ndarray, east: np.ndarray, z_top_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) surface points below the given north/east (NaN where no surface) and their normals."""
    z, normals = cast_down(scene, north, east, z_top_m)
    pts = np.stack([north, east, z], axis=-1)
    return pts, normals


def ortho_tile(grid: MapGrid, frame: LocalFrame, rows: slice, cols: slice, scene, z_top_m: float,
               views: list[View], cfg: MeshConfig, blend_levels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RGB (h, w, 3) float32 and valid mask of one tile of the orthomosaic."""
    north, east = grid.local_ne_block(frame, rows, cols)
    pts, normals = surface_points(scene, north, east, z_top_m)
    rgb, valid, _ = colour_surface(pts, normals, views, cfg, scene, blend_levels)
    return rgb, valid


@dataclass
class AtlasPart:
    """One cell's textured mesh for the orthomosaic: it colours the ground pixels inside `core_bounds`."""

    vertices: np.ndarray  # (N, 3) local NED
    triangles: np.ndarray  # (M, 3)
    uv: np.ndarray  # (N, 2) in [0, 1], v up (TexturedMesh.uv)
    atlas: np.ndarray  # (H, W, 3) uint8
    valid: np.ndarray  # (H, W) bool
    core_bounds: tuple[float, float, float, float]  # (north_min, east_min, north_max, east_max), m


def _centred_scene(part: AtlasPart) -> tuple:
    """(RaycastingScene, centre): coordinates relative to the cell, since float32 ray casting keeps sub-millimetre
    precision near the origin only."""
    from meshing.raycast import make_scene

    centre = part.vertices.mean(axis=0)
    return make_scene(part.vertices - centre, part.triangles), centre


def _atlas_lookup(part: AtlasPart, scene, centre: np.ndarray, north: np.ndarray, east: np.ndarray,
                  z_top_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop points (N,) onto a part's mesh (its `_centred_scene`): hit (N,) bool, atlas colour (hits, 3) float32,
    seen (hits,) bool."""
    import open3d as o3d

    rays = np.zeros((len(north), 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = north - centre[0], east - centre[1], z_top_m - centre[2], 1.0
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    hit = np.isfinite(ans["t_hit"].numpy())
    tri = part.triangles[ans["primitive_ids"].numpy()[hit].astype(np.int64)]
    bary = ans["primitive_uvs"].numpy()[hit].astype(np.float64)  # weights of the triangle's 2nd and 3rd vertex
    uv = (part.uv[tri[:, 0]] * (1 - bary[:, :1] - bary[:, 1:]) + part.uv[tri[:, 1]] * bary[:, :1]
          + part.uv[tri[:, 2]] * bary[:, 1:])
    h, w = part.atlas.shape[:2]
    px = np.stack([uv[:, 0] * w - 0.5, (1.0 - uv[:, 1]) * h - 0.5], axis=1)  # v up -> pixel centres at integers
    col = sample(part.atlas, px)
    r = np.clip(np.round(px[:, 1]).astype(np.int64), 0, h - 1)
    c = np.clip(np.round(px[:, 0]).astype(np.int64), 0, w - 1)
    return hit, col, part.valid[r, c]


def ortho_tile_from_atlases(grid: MapGrid, frame: LocalFrame, rows: slice, cols: slice, parts: list[AtlasPart],
                            z_top_m: float) -> tuple[np.ndarray, np.ndarray]:
    """RGB (h, w, 3) float32 and valid mask of one orthomosaic tile, from the cells' textured meshes.

    Each pixel centre is dropped vertically onto the textured mesh of the cell whose core contains it (cells overlap
    by a margin, and taking one per pixel avoids flicker between two near-coincident surfaces) and takes the atlas
    colour at the hit: the best-view, multi-band blended colour of that surface point, so the map is still a true
    ortho and agrees with the model's texture. Pixels that their own cell missed (ground imaged mostly by pairs of
    a neighbouring cell) are then looked up in the neighbours' margins.
    """
    north, east = grid.local_ne_block(frame, rows, cols)
    north, east = north.ravel(), east.ravel()
    rgb = np.zeros((len(north), 3), np.float32)
    valid = np.zeros(len(north), bool)
    parts = [p for p in parts if len(p.triangles)]
    scenes: dict[int, tuple] = {}  # a part's scene serves both passes
    for own in (True, False):
        for k, part in enumerate(parts):
            if own:
                n0, e0, n1, e1 = part.core_bounds
            else:
                (n0, e0), (n1, e1) = part.vertices[:, :2].min(axis=0), part.vertices[:, :2].max(axis=0)
            idx = np.flatnonzero(~valid & (north >= n0) & (north < n1) & (east >= e0) & (east < e1))
            if len(idx) == 0:
                continue
            if k not in scenes:
                scenes[k] = _centred_scene(part)
            hit, col, seen = _atlas_lookup(part, *scenes[k], north[idx], east[idx], z_top_m)
            where = idx[hit]
            rgb[where] = col
            valid[where] = seen
    shape = (rows.stop - rows.start, cols.stop - cols.start)
    return rgb.reshape(shape + (3,)), valid.reshape(shape)


def tiles(grid: MapGrid, tile_px: int, margin_px: int = 0):
    """(rows, cols, inner_rows, inner_cols) slices of tiles; the outer slices include a margin for blending."""
    for r0 in range(0, grid.height, tile_px):
        for c0 in range(0, grid.width, tile_px):
            r1, c1 = min(grid.height, r0 + tile_px), min(grid.width, c0 + tile_px)
            R0, C0 = max(0, r0 - margin_px), max(0, c0 - margin_px)
            R1, C1 = min(grid.height, r1 + margin_px), min(grid.width, c1 + margin_px)
            yield slice(R0, R1), slice(C0, C1), slice(r0 - R0, r1 - R0), slice(c0 - C0, c1 - C0)


def bathymetry_tile(grid: MapGrid, frame: LocalFrame, rows: slice, cols: slice, scene, z_top_m: float,
                    pair_scenes: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (m, NED z; NaN = no data), uncertainty (m) and observation count of one bathymetry tile.

    The uncertainty is the RMS spread of the per-pair surfaces (`pair_scenes`: RaycastingScenes, or (scene,
    (north_min, east_min, north_max, east_max)) to cast only the pixels over that box) about the fused one; the count
    is the number of pair surfaces over the pixel.
    """
    north, east = grid.local_ne_block(frame, rows, cols)
    z, _ = cast_down(scene, north, east, z_top_m)
    sq = np.zeros_like(z)
    count = np.zeros(z.shape, np.int32)
    for ps in pair_scenes:
        ps, box = ps if isinstance(ps, tuple) else (ps, None)
        # a vertical ray outside a pair mesh's box cannot meet it: a pair covers a quarter of a tile or less
        sel = np.ones(z.shape, bool) if box is None else \
            (north >= box[0]) & (north <= box[2]) & (east >= box[1]) & (east <= box[3])
        if not sel.any():
            continue
        zp = np.full(z.shape, np.nan)
        zp[sel] = cast_down(ps, north[sel], east[sel], z_top_m)[0]
        ok = np.isfinite(zp) & np.isfinite(z)
        sq[ok] += (zp[ok] - z[ok]) ** 2
        count[ok] += 1
    unc = np.where(count > 0, np.sqrt(sq / np.maximum(count, 1)), np.nan)
    return z, unc, count
