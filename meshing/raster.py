"""Triangles onto an integer lattice, vectorised: the nodes that each triangle's box holds, and their weights.

For a few 100,000 vertical rays onto a model of millions of triangles (the coverage figure), this costs a fraction
of building a raycasting scene (docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


def lattice_candidates(a: np.ndarray, b: np.ndarray, shape: tuple[int, int],
                       max_rows: int = 4_000_000) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(triangle, i, j) for every node (i, j) of the lattice [0, shape) that lies in a triangle's bounding box, in
    chunks of about max_rows rows.

    a, b: (3, M) the corners' coordinates along the lattice's first and second axis, in lattice units (node (i, j)
    is at a = i, b = j); corner-major, so that each corner's row is contiguous."""
    # row by row: three contiguous rows, not an axis-0 reduction
    def lo_hi(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.minimum(np.minimum(c[0], c[1]), c[2]), np.maximum(np.maximum(c[0], c[1]), c[2])

    (a0, a1), (b0, b1) = lo_hi(a), lo_hi(b)
    i_lo = np.maximum(np.ceil(a0), 0).astype(np.int64)
    i_hi = np.minimum(np.floor(a1), shape[0] - 1).astype(np.int64)
    j_lo = np.maximum(np.ceil(b0), 0).astype(np.int64)
    j_hi = np.minimum(np.floor(b1), shape[1] - 1).astype(np.int64)
    ni, nj = np.maximum(i_hi - i_lo + 1, 0), np.maximum(j_hi - j_lo + 1, 0)
    count = ni * nj
    has = np.flatnonzero(count)  # small triangles on a coarse lattice mostly hold no node
    ends = np.cumsum(count[has])
    start = 0
    while start < len(has):
        stop = max(int(np.searchsorted(ends, (ends[start - 1] if start else 0) + max_rows, side="right")), start + 1)
        tri = has[start:stop]
        c = count[tri]
        rep = np.repeat(np.arange(len(tri)), c)
        k = np.arange(len(rep)) - np.repeat(np.cumsum(c) - c, c)
        t = tri[rep]
        yield t, i_lo[t] + k // nj[t], j_lo[t] + k % nj[t]
        start = stop


def barycentric(a: np.ndarray, b: np.ndarray, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights (w1, w2) of corners 1 and 2 at the points (qa, qb), for triangles with corners a, b (3, K);
    NaN for triangles without area."""
    d1a, d1b, d2a, d2b = a[1] - a[0], b[1] - b[0], a[2] - a[0], b[2] - b[0]
    dqa, dqb = qa - a[0], qb - b[0]
    det = d1a * d2b - d1b * d2a
    with np.errstate(divide="ignore", invalid="ignore"):
        det = np.where(np.abs(det) > 1e-12, det, np.nan)
        return (dqa * d2b - dqb * d2a) / det, (d1a * dqb - d1b * dqa) / det
