"""Positions of a vehicle or camera over time from a navigation file: TUM, or a CSV naming its columns.

The camera-only mosaic takes any such file to compare its frame motion with, or to georeference the mosaic by.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from core.errors import SensorDataError
from core.formats.textio import parse_float, read_text
from core.trajectory import read_tum


def read_positions(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,), north_east (N, 2)) of a navigation file: TUM (stamp tx ty tz qx qy qz qw; x north, y east) or a
    CSV with a header naming a time column (ts, stamp_s, time, timestamp) and x, y (north, east) or north, east."""
    path = Path(path)
    text = read_text(path, SensorDataError, "navigation file", controls=False)
    first = next((ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")), "")
    if not any(c.isalpha() for c in first):
        tr = read_tum(path)
        return tr.stamp_s, tr.world_T_x[:, :2, 3]
    rows = list(csv.reader(io.StringIO(text)))
    head = [h.strip().lower() for h in rows[0]]
    tcol = next((head.index(c) for c in ("stamp_s", "ts", "time", "timestamp", "t") if c in head), None)
    pair = next(((head.index(a), head.index(b)) for a, b in (("north", "east"), ("x", "y"), ("north_m", "east_m"))
                 if a in head and b in head), None)
    if tcol is None or pair is None:
        raise SensorDataError(f"{path}:1: header {rows[0]} names no time column (stamp_s, ts, time) or no position "
                              "columns (x, y or north, east)")
    out = []
    for n, r in enumerate(rows[1:], 2):
        if not r or not "".join(r).strip():
            continue
        vals = [parse_float(r[c]) if c < len(r) else None for c in (tcol, *pair)]
        if None in vals or not np.all(np.isfinite(vals)):
            raise SensorDataError(f"{path}:{n}: expected numbers in columns {head[tcol]}, {head[pair[0]]}, "
                                  f"{head[pair[1]]}, got {r}")
        out.append(vals)
    if len(out) < 2:
        raise SensorDataError(f"{path}: {len(out)} positions; at least 2 are needed")
    a = np.asarray(out)
    order = np.argsort(a[:, 0], kind="stable")
    return a[order, 0], a[order, 1:]
