"""ACFR `stereo_pose_est.data` (V1 13 columns, V2 15 = V1 plus lat/lon as columns 3-4) and `vehicle_pose_est.data` (11 columns): read and write.

Frames and angles (docs/formats.md, shared ACFR.md):
* X north, Y east, Z down (m) about ORIGIN_LATITUDE / ORIGIN_LONGITUDE. Since version 2 the local frame is a
  transverse Mercator centred on the origin (`core.geo.LocalFrame`) and rows carry lat/lon as well; version 1
  used UTM grid offsets from the origin (inferred), which this module converts to and from with pyproj.
* Stereo rows hold the LEFT camera's orientation: R_nav_cam = Rz(c10) Ry(c9) Rx(c8), rad. For a down-looking rig
  with the image top forward, c10 = heading + 90 deg. Vehicle rows hold roll, pitch, heading: Rz Ry Rx, rad.
* Comment lines start with `%`; the first says `STEREO_POSE_FILE VERSION n` / `VEHICLE_POSE_FILE VERSION n`.
  The reader scans for the keywords (VERSION, ORIGIN_LATITUDE, ORIGIN_LONGITUDE), not for fixed line numbers.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.frames import make_pose, rpy_to_matrix_batch
from core.trajectory import Trajectory
from core.atomic import atomic_open
from core.errors import SensorDataError
from core.formats.textio import parse_float
from core.geo import LocalFrame

logger = logging.getLogger(__name__)

_VERSION_RE = re.compile(r"(STEREO|VEHICLE)_POSE_FILE\s+VERSION\s+(\d+)", re.I)


@dataclass
class StereoPoses:
    """The content of a stereo_pose_est.data: left-camera poses plus per-pair image names and altitudes."""

    trajectory: Trajectory  # world_T_cam_left (local NED), ids = pose ids
    left: list[str]
    right: list[str]
    altitude_m: np.ndarray  # (N,) 0 = unknown
    frame: LocalFrame
    footprint_radius_m: np.ndarray | None = None  # (N,) m
    overlap: np.ndarray | None = None  # (N,) int 0/1
    version: int = 2
    stats: dict = field(default_factory=dict)  # SLAM statistics from the header comments

    def __len__(self) -> int:
        return len(self.trajectory)


@dataclass
class VehiclePoses:
    """The content of a vehicle_pose_est.data: body poses and altitudes."""

    trajectory: Trajectory  # world_T_body (local NED), ids = pose ids
    altitude_m: np.ndarray
    frame: LocalFrame
    version: int = 3
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.trajectory)


def _euler_from_R(R: np.ndarray) -> np.ndarray:
    """(N,3,3) -> (N,3) x, y, z angles with R = Rz(z) Ry(y) Rx(x)."""
    y = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    x = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    z = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack([x, y, z], axis=1)


def _utm_offsets(frame: LocalFrame, north: np.ndarray, east: np.ndarray, inverse: bool = False):
    """Local TM north/east <-> UTM grid offsets from the origin (version 1 files)."""
    from pyproj import Transformer

    utm = f"EPSG:{frame.utm_epsg()}"
    e0, n0 = Transformer.from_crs("EPSG:4326", utm, always_xy=True).transform(frame.origin_lon_deg,
                                                                               frame.origin_lat_deg)
    if not inverse:
        e, n = Transformer.from_crs(frame.proj4, utm, always_xy=True).transform(east, north)
        return np.asarray(n) - n0, np.asarray(e) - e0
    e, n = Transformer.from_crs(utm, frame.proj4, always_xy=True).transform(np.asarray(east) + e0,
                                                                            np.asarray(north) + n0)
    return np.asarray(n), np.asarray(e)


def _f(v: float) -> str:
    return f"{float(v):.16g}"


def _header(kind: str, version: int, stats: dict | None, columns: Sequence[str]) -> list[str]:
    s = stats or {}
    lines = [f"% {kind}_POSE_FILE VERSION {version}", "%", "% Written by seafloor (core/formats/acfr_pose.py)", "%",
             "% SLAM statistics:",
             f"%    Number of augmented poses: {s.get('n_poses', 0)}",
             f"%    State vector size        : {s.get('state_size', 0)}",
             f"%    Number of hypothesised loops: {s.get('n_loop_hypotheses', 0)}",
             f"%    Number of loop closures: {s.get('n_loop_closures', 0)}", "%",
             "% Local navigation frame: X north, Y east, Z down (m) about the origin below; angles in radians.", "%",
             "% Each line of this file contains:"]
    lines += [f"%    {i}) {c}" for i, c in enumerate(columns, 1)]
    lines.append("%")
    return lines


_STEREO_COLS_V2 = ("Pose identifier", "Timestamp (UTC epoch s)", "Latitude (deg)", "Longitude (deg)",
                   "X position (North, m)", "Y position (East, m)", "Z position (Depth, m)",
                   "X-axis Euler angle of the left camera (rad)", "Y-axis Euler angle (rad)",
                   "Z-axis Euler angle (rad)", "Left image name", "Right image name",
                   "Vehicle altitude (m, 0 = unknown)", "Approximate image footprint radius (m)",
                   "Likely trajectory cross-over point (1 = yes)")
_VEHICLE_COLS = ("Pose identifier", "Timestamp (UTC epoch s)", "Latitude (deg)", "Longitude (deg)",
                 "X position (North, m)", "Y position (East, m)", "Z position (Depth, m)", "Roll (rad)",
                 "Pitch (rad)", "Heading (rad)", "Altitude (m, 0 = unknown)")


def _ids(traj: Trajectory) -> np.ndarray:
    return np.asarray(traj.ids, dtype=int) if traj.ids is not None else np.arange(len(traj))


def write_stereo_pose_est(path: str | os.PathLike, traj: Trajectory, left: Sequence[str], right: Sequence[str],
                          altitude_m: np.ndarray, frame: LocalFrame, *, version: int = 2,
                          footprint_radius_m: np.ndarray | None = None, overlap: np.ndarray | None = None,
                          stats: dict | None = None) -> None:
    """Write left-camera poses `traj` (world_T_cam_left) as a stereo_pose_est.data (V1 or V2), atomically.

    Footprint radius defaults to 0.74 x altitude (as in ACFR samples) and overlap to 0.
    """
    n = len(traj)
    if version not in (1, 2):
        raise ValueError(f"stereo_pose_est version must be 1 or 2, got {version}")
    if not (len(left) == len(right) == len(altitude_m) == n):
        raise ValueError(f"need one left/right name and altitude per pose ({n}), got {len(left)}, {len(right)}, "
                         f"{len(altitude_m)}")
    alt = np.nan_to_num(np.asarray(altitude_m, dtype=float), nan=0.0)
    rad = 0.74 * alt if footprint_radius_m is None else np.asarray(footprint_radius_m, dtype=float)
    ov = np.zeros(n, int) if overlap is None else np.asarray(overlap).astype(int)
    p = traj.positions_xyz
    ang = _euler_from_R(traj.rotations)
    lat, lon = frame.to_lat_lon(p[:, 0], p[:, 1])
    x, y = (p[:, 0], p[:, 1]) if version == 2 else _utm_offsets(frame, p[:, 0], p[:, 1])
    cols = _STEREO_COLS_V2 if version == 2 else _STEREO_COLS_V2[:2] + _STEREO_COLS_V2[4:]
    ids = _ids(traj)
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(_header("STEREO", version, {"n_poses": n, **(stats or {})}, cols)) + "\n")
        f.write(f"ORIGIN_LATITUDE  {_f(frame.origin_lat_deg)}\nORIGIN_LONGITUDE {_f(frame.origin_lon_deg)}\n")
        for i in range(n):
            row = [str(int(ids[i])), f"{traj.stamp_s[i]:.6f}"]
            if version == 2:
                row += [_f(lat[i]), _f(lon[i])]
            row += [_f(x[i]), _f(y[i]), _f(p[i, 2]), _f(ang[i, 0]), _f(ang[i, 1]), _f(ang[i, 2]),
                    left[i], right[i], _f(alt[i]), _f(rad[i]), str(int(ov[i]))]
            f.write("\t".join(row) + "\n")


def write_vehicle_pose_est(path: str | os.PathLike, traj: Trajectory, altitude_m: np.ndarray, frame: LocalFrame,
                           *, version: int = 3, stats: dict | None = None) -> None:
    """Write body poses `traj` (world_T_body) as a vehicle_pose_est.data (11 columns), atomically."""
    n = len(traj)
    if len(altitude_m) != n:
        raise ValueError(f"need one altitude per pose ({n}), got {len(altitude_m)}")
    alt = np.nan_to_num(np.asarray(altitude_m, dtype=float), nan=0.0)
    p = traj.positions_xyz
    ang = _euler_from_R(traj.rotations)
    lat, lon = frame.to_lat_lon(p[:, 0], p[:, 1])
    ids = _ids(traj)
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(_header("VEHICLE", version, {"n_poses": n, **(stats or {})}, _VEHICLE_COLS)) + "\n")
        f.write(f"ORIGIN_LATITUDE  {_f(frame.origin_lat_deg)}\nORIGIN_LONGITUDE {_f(frame.origin_lon_deg)}\n")
        for i in range(n):
            row = [str(int(ids[i])), f"{traj.stamp_s[i]:.6f}", _f(lat[i]), _f(lon[i]), _f(p[i, 0]), _f(p[i, 1]),
                   _f(p[i, 2]), _f(ang[i, 0]), _f(ang[i, 1]), _f(ang[i, 2]), _f(alt[i])]
            f.write("\t".join(row) + "\n")


_STAT_KEYS = (("augmented poses", "n_poses"), ("state vector size", "state_size"),
              ("hypothesised loops", "n_loop_hypotheses"), ("loop closures", "n_loop_closures"))


def _scan(path: Path, kind: str) -> tuple[int | None, float | None, float | None, dict, list[tuple[int, list[str]]]]:
    try:
        lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such {kind.lower()}_pose_est.data file") from None
    version = lat0 = lon0 = None
    stats: dict = {}
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("%"):
            m = _VERSION_RE.search(s)
            if m:
                if m.group(1).upper() != kind:
                    raise SensorDataError(f"{path}:{lineno}: is a {m.group(1).upper()}_POSE_FILE, expected "
                                          f"{kind}_POSE_FILE")
                version = int(m.group(2))
            low = s.lower()
            for text, key in _STAT_KEYS:
                if text in low and ":" in s:
                    x = parse_float(s.rsplit(":", 1)[1].strip())
                    if x is not None and math.isfinite(x):  # a statistic is informative only: skip a bad one
                        stats[key] = int(x)
            continue
        toks = s.split()
        if toks[0].upper() in ("ORIGIN_LATITUDE", "ORIGIN_LONGITUDE"):
            if len(toks) < 2:
                raise SensorDataError(f"{path}:{lineno}: {toks[0]} without a value, expected '{toks[0]} <deg>'")
            val = parse_float(toks[1])
            if val is None:
                raise SensorDataError(f"{path}:{lineno}: {toks[0]} {toks[1][:40]!r} is not a number")
            limit = 90.0 if toks[0].upper() == "ORIGIN_LATITUDE" else 180.0
            if not (math.isfinite(val) and abs(val) <= limit):
                raise SensorDataError(f"{path}:{lineno}: {toks[0]} {toks[1][:40]!r} is not a latitude/longitude "
                                      f"in degrees (|value| <= {limit:g})")
            if toks[0].upper() == "ORIGIN_LATITUDE":
                lat0 = val
            else:
                lon0 = val
            continue
        rows.append((lineno, toks))
    if lat0 is None or lon0 is None:
        raise SensorDataError(f"{path}: no ORIGIN_LATITUDE / ORIGIN_LONGITUDE lines")
    return version, lat0, lon0, stats, rows


def _numbers(path: Path, lineno: int, toks: list[str], idx: Sequence[int],
             integers: Sequence[int] = ()) -> list[float]:
    """The numbers in columns `idx` (0-based) of a row: finite, and whole numbers in columns `integers`."""
    out = []
    for i in idx:
        x = parse_float(toks[i])
        if x is None:
            raise SensorDataError(f"{path}:{lineno}: column {i + 1} {toks[i][:40]!r} is not a number")
        if not math.isfinite(x):
            raise SensorDataError(f"{path}:{lineno}: column {i + 1} {toks[i][:40]!r} is not finite")
        if i in integers and (x != int(x) or abs(x) > 2**62):
            raise SensorDataError(f"{path}:{lineno}: column {i + 1} {toks[i][:40]!r} is not an integer")
        out.append(x)
    return out


def _check_latlon(path: Path, frame: LocalFrame, lat: np.ndarray, lon: np.ndarray, x: np.ndarray,
                  y: np.ndarray, meta: dict) -> None:
    n, e = frame.to_north_east(lat, lon)
    err = float(np.max(np.hypot(n - x, e - y))) if len(x) else 0.0
    meta["latlon_xy_mismatch_m"] = err
    if err > 0.05:
        logger.warning("%s: lat/lon and X/Y columns disagree by up to %.3f m (X/Y used)", path, err)


def read_stereo_pose_est(path: str | os.PathLike) -> StereoPoses:
    """Read a stereo_pose_est.data (V1 13 or V2 15 columns) into left-camera poses (world_T_cam_left)."""
    path = Path(path)
    version, lat0, lon0, stats, rows = _scan(path, "STEREO")
    if not rows:
        raise SensorDataError(f"{path}: no pose rows")
    if version is None:
        version = 2 if len(rows[0][1]) == 15 else 1
        logger.warning("%s: no STEREO_POSE_FILE VERSION line; %d columns -> version %d", path, len(rows[0][1]),
                       version)
    ncol = {1: 13, 2: 15}.get(version)
    if ncol is None:
        raise SensorDataError(f"{path}: STEREO_POSE_FILE VERSION {version} is not supported (1 or 2)")
    frame = LocalFrame(lat0, lon0)
    ids, t, lat, lon, xyz, ang, left, right, alt, rad, ov = ([] for _ in range(11))
    for lineno, toks in rows:
        if len(toks) != ncol:
            raise SensorDataError(f"{path}:{lineno}: has {len(toks)} columns, expected {ncol} (version {version}: "
                                  "id stamp " + ("lat lon " if version == 2 else "") +
                                  "x y z ax ay az left right altitude radius overlap)")
        o = 2 if version == 2 else 0
        num = _numbers(path, lineno, toks, [0, 1, *range(2, 2 + o), *range(2 + o, 8 + o), 10 + o, 11 + o, 12 + o],
                       integers=(0, 12 + o))
        ids.append(int(num[0]))
        t.append(num[1])
        if version == 2:
            lat.append(num[2])
            lon.append(num[3])
        xyz.append(num[2 + o: 5 + o])
        ang.append(num[5 + o: 8 + o])
        left.append(toks[8 + o])
        right.append(toks[9 + o])
        alt.append(num[8 + o])
        rad.append(num[9 + o])
        ov.append(int(num[10 + o]))
    xyz_a = np.asarray(xyz)
    meta: dict = {"source": str(path), "version": version}
    if version == 1:
        n, e = _utm_offsets(frame, xyz_a[:, 0], xyz_a[:, 1], inverse=True)
        xyz_a[:, 0], xyz_a[:, 1] = n, e
        meta["projection"] = "utm offsets (version 1), converted to the local transverse Mercator"
    else:
        _check_latlon(path, frame, np.asarray(lat), np.asarray(lon), xyz_a[:, 0], xyz_a[:, 1], meta)
    a = np.asarray(ang)
    R = rpy_to_matrix_batch(a[:, 0], a[:, 1], a[:, 2])
    T = np.stack([make_pose(R[i], xyz_a[i]) for i in range(len(R))])
    traj = Trajectory(np.asarray(t), T, ids=np.asarray(ids), meta=meta)
    return StereoPoses(traj, left, right, np.asarray(alt), frame, np.asarray(rad), np.asarray(ov), version, stats)


def read_vehicle_pose_est(path: str | os.PathLike) -> VehiclePoses:
    """Read a vehicle_pose_est.data (11 columns) into body poses (world_T_body)."""
    path = Path(path)
    version, lat0, lon0, stats, rows = _scan(path, "VEHICLE")
    if not rows:
        raise SensorDataError(f"{path}: no pose rows")
    frame = LocalFrame(lat0, lon0)
    a = []
    for lineno, toks in rows:
        if len(toks) != 11:
            raise SensorDataError(f"{path}:{lineno}: has {len(toks)} columns, expected 11 (id stamp lat lon x y z "
                                  "roll pitch heading altitude)")
        a.append(_numbers(path, lineno, toks, range(11), integers=(0,)))
    A = np.asarray(a)
    meta: dict = {"source": str(path), "version": version}
    _check_latlon(path, frame, A[:, 2], A[:, 3], A[:, 4], A[:, 5], meta)
    R = rpy_to_matrix_batch(A[:, 7], A[:, 8], A[:, 9])
    T = np.stack([make_pose(R[i], A[i, 4:7]) for i in range(len(A))])
    traj = Trajectory(A[:, 1], T, ids=A[:, 0].astype(int), meta=meta)
    return VehiclePoses(traj, A[:, 10].copy(), frame, version or 3, stats)
