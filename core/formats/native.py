"""seafloor's native navigation format for vehicles that are not ACFR: a folder of CSV files (docs/native-format.md).

    <dive>/nav/dvl.csv        stamp_s,vx_mps,vy_mps,vz_mps,altitude_m,valid   (velocity in DVL axes; valid 1/0)
    <dive>/nav/depth.csv      stamp_s,depth_m                                 (positive down)
    <dive>/nav/attitude.csv   stamp_s,roll_deg,pitch_deg,heading_deg          (world_R_body = Rz Ry Rx)
    <dive>/nav/usbl.csv       stamp_s,north_m,east_m,depth_m,ship_north_m,ship_east_m,slant_range_m,bearing_deg
    <dive>/nav/gps.csv        stamp_s,north_m,east_m   or   stamp_s,latitude_deg,longitude_deg
    <dive>/nav/images.csv     stamp_s,left,right                              (one row per stereo pair)

The first non-comment line is the header; columns may come in any order; `#` starts a comment line; empty or `nan`
cells are missing values (allowed only in optional columns and in the velocity of an invalid DVL ping). usbl.csv, gps.csv and images.csv are optional.
A malformed row is an error naming file:line; duplicate and backwards stamps are skipped and counted.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.measurements import (DepthSamples, DvlSamples, GpsFixes, ImagePairs,
                                     NavMeasurements, ReadReport, UsblFixes)
from core.atomic import atomic_write_text
from core.errors import SensorDataError
from core.formats.textio import read_text

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Table:
    name: str
    required: tuple[str, ...]
    optional: tuple[str, ...] = ()
    text: tuple[str, ...] = ()  # columns kept as strings
    nan_ok: tuple[str, ...] = ()  # required columns that may hold nan (e.g. velocity of an invalid ping)


TABLES = {
    "dvl": _Table("dvl.csv", ("stamp_s", "vx_mps", "vy_mps", "vz_mps"), ("altitude_m", "valid"),
                  nan_ok=("vx_mps", "vy_mps", "vz_mps")),
    "depth": _Table("depth.csv", ("stamp_s", "depth_m")),
    "attitude": _Table("attitude.csv", ("stamp_s", "roll_deg", "pitch_deg", "heading_deg")),
    "usbl": _Table("usbl.csv", ("stamp_s", "north_m", "east_m", "depth_m"),
                   ("ship_north_m", "ship_east_m", "slant_range_m", "bearing_deg")),
    "gps": _Table("gps.csv", ("stamp_s",), ("north_m", "east_m", "latitude_deg", "longitude_deg")),
    "images": _Table("images.csv", ("stamp_s", "left", "right"), text=("left", "right")),
}


def _read_table(path: Path, table: _Table, report: ReadReport) -> dict[str, np.ndarray | list]:
    text = read_text(path, SensorDataError, "file (native navigation format, see docs/native-format.md)",
                     controls=False)
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise SensorDataError(f"{path}: empty; expected a header line {','.join(table.required)}")
    hline, header_text = lines[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    missing = [c for c in table.required if c not in header]
    if missing:
        raise SensorDataError(f"{path}:{hline}: header lacks {', '.join(missing)}; expected columns "
                              f"{','.join(table.required + table.optional)}")
    known = set(table.required + table.optional)
    for c in header:
        if c not in known:
            report.add(f"unknown column {c} in {table.name} (ignored)", f"{path}:{hline}")
    cols: dict[str, list] = {c: [] for c in header if c in known}
    idx = {c: header.index(c) for c in cols}
    last_t = -math.inf
    for lineno, ln in lines[1:]:
        cells = [c.strip() for c in next(csv.reader([ln]))]
        if len(cells) != len(header):
            raise SensorDataError(f"{path}:{lineno}: has {len(cells)} fields, expected {len(header)} "
                                  f"({','.join(header)})")
        row = {}
        for c, j in idx.items():
            v = cells[j]
            if c in table.text:
                if not v:
                    raise SensorDataError(f"{path}:{lineno}: empty {c}")
                row[c] = v
                continue
            if v == "" or v.lower() == "nan":
                if c in table.required and c not in table.nan_ok:
                    raise SensorDataError(f"{path}:{lineno}: {c} is missing, expected a number")
                row[c] = math.nan
                continue
            try:
                row[c] = float(v)
            except ValueError:
                raise SensorDataError(f"{path}:{lineno}: {c} {v!r} is not a number") from None
            if c in table.required and c not in table.nan_ok and not math.isfinite(row[c]):
                raise SensorDataError(f"{path}:{lineno}: {c} {v!r} is not finite")
        t = row["stamp_s"]
        if t == last_t:
            report.add(f"duplicate stamp ({table.name})", f"{path}:{lineno}")
            continue
        if t < last_t:
            report.add(f"backwards stamp ({table.name})", f"{path}:{lineno}")
            continue
        last_t = t
        for c in cols:
            cols[c].append(row[c])
    return {c: (v if c in table.text else np.asarray(v, dtype=float)) for c, v in cols.items()}


def _col(t: dict, name: str, n: int) -> np.ndarray:
    return t[name] if name in t else np.full(n, math.nan)


def read_native_nav(folder: str | os.PathLike, options=None) -> tuple[NavMeasurements, ReadReport]:
    """Read a native navigation folder. `options`: a RawReadOptions or DiveSpec (offsets, origin; see RawReadOptions.from_spec)."""
    from core.formats.acfr_raw import RawReadOptions, attitude_from_degrees

    opt = RawReadOptions.coerce(options)
    folder = Path(folder)
    if not folder.is_dir():
        raise SensorDataError(f"{folder}: no such folder (native navigation format: dvl.csv, depth.csv, "
                              "attitude.csv, ...)")
    off = opt.time_offsets_s
    report = ReadReport()
    d = _read_table(folder / "dvl.csv", TABLES["dvl"], report)
    n = len(d["stamp_s"])
    v = np.stack([d["vx_mps"], d["vy_mps"], d["vz_mps"]], axis=1) if n else np.zeros((0, 3))
    valid = np.nan_to_num(_col(d, "valid", n), nan=1.0) != 0
    valid &= np.all(np.isfinite(v), axis=1)
    if opt.body_R_dvl is not None:
        v = v @ np.asarray(opt.body_R_dvl, dtype=float).T
    alt = _col(d, "altitude_m", n)
    dvl = DvlSamples(d["stamp_s"] + off.get("dvl", 0.0), v, np.where(alt > 0, alt, np.nan), valid)
    p = _read_table(folder / "depth.csv", TABLES["depth"], report)
    depth = DepthSamples(p["stamp_s"] + off.get("depth", 0.0), p["depth_m"])
    a = _read_table(folder / "attitude.csv", TABLES["attitude"], report)
    rows = np.stack([a["stamp_s"] + off.get("attitude", 0.0), a["roll_deg"], a["pitch_deg"], a["heading_deg"]],
                    axis=1)
    R_att = None if opt.body_R_attitude is None else np.asarray(opt.body_R_attitude, dtype=float)
    attitude = attitude_from_degrees(rows.reshape(-1, 4), "native", R_att)
    usbl = gps = images = None
    if (folder / "usbl.csv").exists():
        u = _read_table(folder / "usbl.csv", TABLES["usbl"], report)
        m = len(u["stamp_s"])
        usbl = UsblFixes(u["stamp_s"] + off.get("usbl", 0.0),
                         np.stack([u["north_m"], u["east_m"], u["depth_m"]], axis=1).reshape(-1, 3),
                         np.stack([_col(u, "ship_north_m", m), _col(u, "ship_east_m", m)], axis=1).reshape(-1, 2),
                         _col(u, "slant_range_m", m), np.deg2rad(_col(u, "bearing_deg", m)))
    if (folder / "gps.csv").exists():
        path = folder / "gps.csv"
        g = _read_table(path, TABLES["gps"], report)
        if "north_m" in g and "east_m" in g:
            ne = np.stack([g["north_m"], g["east_m"]], axis=1)
        elif "latitude_deg" in g and "longitude_deg" in g:
            if opt.local_frame is None:
                raise SensorDataError(f"{path}: latitude/longitude columns need the dive origin")
            nn, ee = opt.local_frame.to_north_east(g["latitude_deg"], g["longitude_deg"])
            ne = np.stack([nn, ee], axis=1)
        else:
            raise SensorDataError(f"{path}:1: expected columns north_m,east_m or latitude_deg,longitude_deg")
        gps = GpsFixes(g["stamp_s"] + off.get("gps", 0.0), ne.reshape(-1, 2))
    if (folder / "images.csv").exists():
        images = read_native_images(folder / "images.csv", off.get("images", 0.0), report)
    nav = NavMeasurements(dvl, depth, attitude, usbl, gps, images, report)
    return nav, report


def read_native_images(path: str | os.PathLike, offset_s: float = 0.0,
                       report: ReadReport | None = None) -> ImagePairs:
    """images.csv (stamp_s,left,right) -> ImagePairs."""
    report = report if report is not None else ReadReport()
    t = _read_table(Path(path), TABLES["images"], report)
    return ImagePairs(t["stamp_s"] + offset_s, list(t["left"]), list(t["right"]))


def _csv(header: list[str], columns: list) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in zip(*columns):
        w.writerow([(x if isinstance(x, str) else ("nan" if not np.isfinite(x) else repr(float(x)))) for x in row])
    return buf.getvalue()


def write_native_nav(folder: str | os.PathLike, nav: NavMeasurements, *, body_R_dvl: np.ndarray | None = None) -> None:
    """Write `nav` as a native navigation folder (each file atomically). DVL velocities go out in DVL axes."""
    folder = Path(folder)
    v = nav.dvl.velocity_body_mps
    if body_R_dvl is not None:
        v = v @ np.asarray(body_R_dvl, dtype=float)
    atomic_write_text(folder / "dvl.csv", _csv(
        ["stamp_s", "vx_mps", "vy_mps", "vz_mps", "altitude_m", "valid"],
        [nav.dvl.stamp_s, v[:, 0], v[:, 1], v[:, 2], nav.dvl.altitude_m,
         ["1" if x else "0" for x in nav.dvl.valid]]))
    atomic_write_text(folder / "depth.csv", _csv(["stamp_s", "depth_m"], [nav.depth.stamp_s, nav.depth.depth_m]))
    a = nav.attitude
    atomic_write_text(folder / "attitude.csv", _csv(
        ["stamp_s", "roll_deg", "pitch_deg", "heading_deg"],
        [a.stamp_s, np.rad2deg(a.roll_rad), np.rad2deg(a.pitch_rad), np.mod(np.rad2deg(a.heading_rad), 360.0)]))
    if nav.usbl is not None:
        u = nav.usbl
        atomic_write_text(folder / "usbl.csv", _csv(
            ["stamp_s", "north_m", "east_m", "depth_m", "ship_north_m", "ship_east_m", "slant_range_m",
             "bearing_deg"],
            [u.stamp_s, *u.position_ned_m.T, *u.ship_ne_m.T, u.slant_range_m, np.rad2deg(u.bearing_rad)]))
    if nav.gps is not None:
        atomic_write_text(folder / "gps.csv", _csv(["stamp_s", "north_m", "east_m"],
                                                   [nav.gps.stamp_s, *nav.gps.position_ne_m.T]))
    if nav.images is not None:
        im = nav.images
        atomic_write_text(folder / "images.csv", _csv(["stamp_s", "left", "right"],
                                                      [im.stamp_s, list(im.left), list(im.right)]))
