"""Spatial cells for bounded-memory fusion: a square grid in north/east, each cell fused over a margin, cropped
to its core and welded to its neighbours.

Cells are aligned to the world origin (cell (i, j) covers north [i s, (i+1) s), east [j s, (j+1) s)), and so is
Open3D's voxel grid, so two neighbours that integrate the same pairs in the same order compute bit-identical TSDF
values, and so identical triangles, in their shared margin. Each cell keeps the triangles whose centroid is in its
core: the two halves of the surface meet on shared vertices, which `stitch` welds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshing.config import MeshConfig


@dataclass(frozen=True)
class Cell:
    i: int  # north index
    j: int  # east index
    size_m: float
    margin_m: float

    @property
    def name(self) -> str:
        return f"cell_{self.i:+04d}_{self.j:+04d}"

    @property
    def core_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max), m."""
        s = self.size_m
        return (self.i * s, self.j * s, (self.i + 1) * s, (self.j + 1) * s)

    @property
    def fuse_bounds(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.core_bounds
        m = self.margin_m
        return (x0 - m, y0 - m, x1 + m, y1 + m)


def overlaps(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    """Whether boxes (x_min, y_min, x_max, y_max) overlap, touching included."""
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def overlapping(boxes: np.ndarray, box: tuple[float, float, float, float]) -> list[int]:
    """Indices of the finite boxes (N, 4) that overlap `box` (touching included): overlaps() on all at once, for
    the loops over cells or tiles that test every pair's box (in Python they grew with the square of a dive)."""
    B = np.asarray(boxes, float).reshape(-1, 4)
    hit = np.all(np.isfinite(B), axis=1) & (B[:, 0] <= box[2]) & (box[0] <= B[:, 2]) & (B[:, 1] <= box[3]) \
        & (box[1] <= B[:, 3])
    return np.flatnonzero(hit).tolist()


def occupied_cells(vertices_xy: np.ndarray, cell_size_m: float) -> np.ndarray:
    """(K, 2) int indices (i, j) of the cells that hold any of the points."""
    if len(vertices_xy) == 0:
        return np.zeros((0, 2), np.int64)
    return np.unique(np.floor(np.asarray(vertices_xy, float)[:, :2] / cell_size_m).astype(np.int64), axis=0)


def plan_cells(pair_bounds_xy: list[tuple[float, float, float, float]], cfg: MeshConfig,
               pair_cells: list[np.ndarray] | None = None) -> list[tuple[Cell, list[int]]]:
    """The cells that hold pair geometry, each with the (sorted) indices of the pairs that touch its fuse area.

    Args:
        pair_bounds_xy: per pair (x_min, y_min, x_max, y_max) of its placed mesh, m (world north/east).
        pair_cells: per pair `occupied_cells(its vertices, cfg.cell_size_m)`; a cell is made only where a pair has
            vertices (a rotated footprint's bounding box covers cells it does not reach). Without them, every cell
            under a bounding box is made.
    """
    s = cfg.cell_size_m
    cells: dict[tuple[int, int], list[int]] = {}
    for k, b in enumerate(pair_bounds_xy):
        if not np.all(np.isfinite(b)):
            continue
        if pair_cells is not None:
            for i, j in np.asarray(pair_cells[k], np.int64).reshape(-1, 2):
                cells.setdefault((int(i), int(j)), [])
            continue
        for i in range(int(np.floor(b[0] / s)), int(np.floor(b[2] / s)) + 1):
            for j in range(int(np.floor(b[1] / s)), int(np.floor(b[3] / s)) + 1):
                cells.setdefault((i, j), [])
    B = np.asarray(pair_bounds_xy, float).reshape(-1, 4)
    out = []
    for (i, j) in sorted(cells):
        cell = Cell(i, j, s, cfg.cell_margin_m)
        out.append((cell, overlapping(B, cell.fuse_bounds)))
    return out


def crop_to_core(vertices: np.ndarray, triangles: np.ndarray, cell: Cell) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles whose centroid lies in the cell's core [x0, x1) x [y0, y1); unused vertices removed.

    Returns vertices, triangles and the indices of the kept vertices in the input (for per-vertex attributes).
    """
    if len(triangles) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int64)
    c = vertices[triangles].mean(axis=1)
    x0, y0, x1, y1 = cell.core_bounds
    keep = (c[:, 0] >= x0) & (c[:, 0] < x1) & (c[:, 1] >= y0) & (c[:, 1] < y1)
    tris = triangles[keep]
    used = np.unique(tris)
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[tris].astype(np.int32), used


def stitch(parts: list[tuple[np.ndarray, np.ndarray]], weld_tol_m: float = 1e-6,
           attributes: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Concatenate cell meshes and weld vertices that coincide (to weld_tol_m) into one.

    Returns vertices, triangles and the concatenated per-vertex attributes (first occurrence kept), if given.
    """
    parts = [(np.asarray(v, float), np.asarray(f, np.int64)) for v, f in parts if len(f)]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), None
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    V = np.concatenate([v for v, _ in parts])
    F = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
    key = np.round(V / weld_tol_m).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    F = inverse.ravel()[F]
    # Triangles that collapsed in the weld (degenerate) are dropped
    ok = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    attr = None
    if attributes is not None:
        attr = np.concatenate([a for a in attributes if len(a)])[first]
    return V[first], F[ok].astype(np.int32), attr


def boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """(E, 2) edges used by exactly one triangle (the mesh's open boundary)."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e = np.sort(e, axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return uniq[count == 1]
