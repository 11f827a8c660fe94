"""The habitat class map: image footprints' classes voted onto a north-up grid (a GeoTIFF's raster), and the colours
of its colour table."""

from __future__ import annotations

import numpy as np

NO_DATA = 255
"""Value of cells no image covers (the GeoTIFF's nodata)."""

COLOURS: tuple[tuple[int, int, int], ...] = (
    (230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178), (213, 94, 0), (204, 121, 167),
    (0, 0, 0),
    (51, 34, 136), (68, 170, 153), (153, 153, 51), (204, 102, 119), (136, 34, 85), (221, 221, 221),
)
"""(r, g, b) of class index i (cycling beyond the table): first the eight colours of Okabe and Ito (2008), told apart
under the common colour-vision deficiencies, then six of Paul Tol's 'muted' scheme."""

_PAIRS_PER_CHUNK = 2_000_000  # (image, cell) pairs voted at once: bounds the memory of a fine map of a long dive


def colour_table(n_classes: int) -> dict[int, tuple[int, int, int, int]]:
    """{value: (r, g, b, alpha)} for classes 0..n_classes-1 and NO_DATA (transparent), as rasterio's
    write_colormap takes it."""
    if not 0 <= n_classes <= NO_DATA:
        raise ValueError(f"n_classes must be in 0..{NO_DATA}, got {n_classes}")
    table = {i: (*COLOURS[i % len(COLOURS)], 255) for i in range(n_classes)}
    table[NO_DATA] = (0, 0, 0, 0)
    return table


def rasterise(centres_ne: np.ndarray, half_extent_m: np.ndarray, classes: np.ndarray, resolution_m: float,
              n_classes: int) -> tuple[np.ndarray, float, float]:
    """Vote the images' classes onto a grid: each cell takes the class of most of the images whose footprint covers
    its centre; a tie goes to the tied class of the image whose centre is nearest the cell's (then to the lower
    class index). An image too small to cover any cell centre votes for the cell holding its centre.

    The grid's edges are multiples of `resolution_m`, so maps of the same dive at the same resolution line up.

    Args:
        centres_ne: (n, 2) footprint centres (north, east), m, in the dive's local frame.
        half_extent_m: (n, 2) half sizes of each footprint along north and east, m (axis-aligned boxes).
        classes: (n,) int class of each image in 0..n_classes-1.
        resolution_m: cell size, m.
        n_classes: number of classes (< NO_DATA).
    Returns:
        (rows, cols) uint8 classes (NO_DATA where no image covers the cell), rows from north to south and columns
        from west to east (GeoTIFF order); the north edge of the first row and the west edge of the first column, m.
    """
    c = np.asarray(centres_ne, dtype=np.float64)
    h = np.asarray(half_extent_m, dtype=np.float64)
    k = np.asarray(classes)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
        raise ValueError(f"centres_ne must have shape (n, 2) with n >= 1, got {c.shape}")
    n = len(c)
    if h.shape != (n, 2):
        raise ValueError(f"half_extent_m must have shape ({n}, 2), got {h.shape}")
    if k.shape != (n,) or not np.issubdtype(k.dtype, np.integer):
        raise ValueError(f"classes must have shape ({n},) and an integer dtype, got {k.shape} {k.dtype}")
    if not (np.isfinite(c).all() and np.isfinite(h).all()) or (h < 0).any():
        raise ValueError("centres_ne and half_extent_m must be finite, half extents >= 0")
    if not 1 <= n_classes < NO_DATA:
        raise ValueError(f"n_classes must be in 1..{NO_DATA - 1}, got {n_classes}")
    if k.min() < 0 or k.max() >= n_classes:
        raise ValueError(f"classes must lie in 0..{n_classes - 1}, got {k.min()}..{k.max()}")
    if not resolution_m > 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    res = float(resolution_m)
    k = k.astype(np.int64)

    north_max = float(np.ceil((c[:, 0] + h[:, 0]).max() / res) * res)
    north_min = float(np.floor((c[:, 0] - h[:, 0]).min() / res) * res)
    east_min = float(np.floor((c[:, 1] - h[:, 1]).min() / res) * res)
    east_max = float(np.ceil((c[:, 1] + h[:, 1]).max() / res) * res)
    rows = max(1, int(round((north_max - north_min) / res)))
    cols = max(1, int(round((east_max - east_min) / res)))

    # Cells whose centre (north_max - (r + 0.5) res, east_min + (c + 0.5) res) lies in each footprint
    r_lo = np.ceil((north_max - (c[:, 0] + h[:, 0])) / res - 0.5).astype(np.int64)
    r_hi = np.floor((north_max - (c[:, 0] - h[:, 0])) / res - 0.5).astype(np.int64)
    c_lo = np.ceil((c[:, 1] - h[:, 1] - east_min) / res - 0.5).astype(np.int64)
    c_hi = np.floor((c[:, 1] + h[:, 1] - east_min) / res - 0.5).astype(np.int64)
    r_own = np.floor((north_max - c[:, 0]) / res).astype(np.int64)
    c_own = np.floor((c[:, 1] - east_min) / res).astype(np.int64)
    r_lo, r_hi = np.where(r_lo > r_hi, r_own, r_lo), np.where(r_lo > r_hi, r_own, r_hi)
    c_lo, c_hi = np.where(c_lo > c_hi, c_own, c_lo), np.where(c_lo > c_hi, c_own, c_hi)
    r_lo, r_hi = np.clip(r_lo, 0, rows - 1), np.clip(r_hi, 0, rows - 1)
    c_lo, c_hi = np.clip(c_lo, 0, cols - 1), np.clip(c_hi, 0, cols - 1)
    n_r, n_c = r_hi - r_lo + 1, c_hi - c_lo + 1
    per_image = n_r * n_c

    size = rows * cols * n_classes
    votes = np.zeros(size, dtype=np.int32)
    nearest = np.full(size, np.inf, dtype=np.float32)  # per cell and class: distance to the nearest centre of a covering image
    bounds = np.r_[0, np.cumsum(per_image)]
    start = 0
    while start < n:
        # images [start, stop) with at most _PAIRS_PER_CHUNK (image, cell) pairs (one image at least)
        stop = max(start + 1, int(np.searchsorted(bounds, bounds[start] + _PAIRS_PER_CHUNK, side="right")) - 1)
        idx = np.arange(start, stop)
        image = np.repeat(idx, per_image[idx])
        offset = np.arange(len(image)) - np.repeat(bounds[idx] - bounds[start], per_image[idx])
        r = r_lo[image] + offset // n_c[image]
        col = c_lo[image] + offset % n_c[image]
        flat = (r * cols + col) * n_classes + k[image]
        lo = int(flat.min())  # a chunk's images lie close together along the track: count over their span only
        counts = np.bincount(flat - lo)
        votes[lo:lo + len(counts)] += counts.astype(np.int32)
        distance = np.hypot(north_max - (r + 0.5) * res - c[image, 0], east_min + (col + 0.5) * res - c[image, 1])
        np.minimum.at(nearest, flat, distance.astype(np.float32))
        start = stop

    votes = votes.reshape(rows, cols, n_classes)
    nearest = nearest.reshape(rows, cols, n_classes)
    top = votes.max(axis=2, keepdims=True)
    tied_distance = np.where((votes == top) & (top > 0), nearest, np.inf)
    grid = np.argmin(tied_distance, axis=2).astype(np.uint8)  # argmin: the lower class among exact ties
    grid[top[..., 0] == 0] = NO_DATA
    return grid, north_max, east_min
