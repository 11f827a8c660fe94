"""Trajectory products of the navigation stages, in every format they are written in.

`write_dive_solution(dive, name, camera, body, ...)` writes the trajectory product `name` (pipeline.dive.TRAJECTORIES)
in each of its formats, at the paths `dive.trajectory(name, fmt)` gives:
  tum              stamp tx ty tz qx qy qz qw: the LEFT camera, local NED (evo reads it)
  csv              the same poses with lat/lon, Euler angles and the 21 unique covariance values
  stereo_pose_est  ACFR stereo pose file (left camera), via core.formats.acfr_pose
  vehicle_pose_est ACFR vehicle pose file (body), via core.formats.acfr_pose
  nav_standard     oplab's processed vehicle CSV (body), via core.formats.oplab.write_oplab_nav_csv
  geojson          the camera track as a LineString of lon/lat (WGS84), plus USBL fixes as points

CSV columns (docs/navigation.md): `pose_id,stamp_s,x_north_m,y_east_m,z_down_m,qx,qy,qz,qw,latitude_deg,
longitude_deg,roll_deg,pitch_deg,yaw_deg,cov_00,cov_01,...,cov_55` (the upper triangle, row by row, 21 values) of the
6x6 covariance in GTSAM Pose3 tangent order (rotation rad, translation m, in the camera's own frame); empty when a
solution has no covariances.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from core.frames import matrix_to_rpy
from core.trajectory import Trajectory, write_tum
from core.atomic import atomic_open, atomic_write_text
from core.errors import SensorDataError
from core.geo import LocalFrame

_IU = np.triu_indices(6)
COV_COLS = [f"cov_{r}{c}" for r, c in zip(*_IU)]
CSV_COLS = ["pose_id", "stamp_s", "x_north_m", "y_east_m", "z_down_m", "qx", "qy", "qz", "qw", "latitude_deg",
            "longitude_deg", "roll_deg", "pitch_deg", "yaw_deg", *COV_COLS]


def write_trajectory_csv(path: str | os.PathLike, traj: Trajectory, frame: LocalFrame | None = None) -> None:
    """Write the CSV with covariances (see the module docstring), atomically."""
    p, q = traj.positions_xyz, traj.quat_xyzw
    ids = traj.ids if traj.ids is not None else np.arange(len(traj))
    if frame is not None:
        lat, lon = frame.to_lat_lon(p[:, 0], p[:, 1])
    else:
        lat = lon = np.full(len(traj), np.nan)
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(",".join(CSV_COLS) + "\n")
        for k in range(len(traj)):
            r, pi, y = np.rad2deg(matrix_to_rpy(traj.world_T_x[k, :3, :3]))
            row = [str(int(ids[k])), f"{traj.stamp_s[k]:.6f}", *(f"{v:.6f}" for v in p[k]),
                   *(f"{v:.9f}" for v in q[k]), f"{lat[k]:.9f}", f"{lon[k]:.9f}", f"{r:.5f}", f"{pi:.5f}",
                   f"{np.mod(y, 360.0):.5f}"]
            if traj.covariance is not None:
                row += [f"{v:.6e}" for v in traj.covariance[k][_IU]]
            else:
                row += [""] * len(COV_COLS)
            f.write(",".join(row) + "\n")


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """A trajectory product: a .csv (with covariances), or a .tum, preferring the .csv of the same stem beside it."""
    from core.trajectory import read_tum

    p = Path(path)
    if p.suffix == ".csv":
        return read_trajectory_csv(p)
    if p.suffix in (".tum", ".txt"):
        csv = p.with_suffix(".csv")
        if csv.exists():
            try:
                return read_trajectory_csv(csv)
            except SensorDataError:
                pass
        return read_tum(p)
    raise SensorDataError(f"{p}: expected a .tum or .csv trajectory")


def read_trajectory_csv(path: str | os.PathLike) -> Trajectory:
    """Read a trajectory CSV written by write_trajectory_csv (covariances when present); file:line errors."""
    try:
        lines = open(path, encoding="utf-8").read().splitlines()
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such trajectory CSV") from None
    if not lines or lines[0].strip().split(",") != CSV_COLS:
        raise SensorDataError(f"{path}:1: expected the header {','.join(CSV_COLS[:5])},... ({len(CSV_COLS)} columns)")
    ids, rows, covs = [], [], []
    for lineno, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        parts = line.split(",")
        if len(parts) != len(CSV_COLS):
            raise SensorDataError(f"{path}:{lineno}: has {len(parts)} columns, expected {len(CSV_COLS)}")
        try:
            ids.append(int(parts[0]))
            rows.append([float(v) for v in parts[1:9]])
            covs.append([float(v) for v in parts[14:]] if parts[14] != "" else None)
        except ValueError:
            raise SensorDataError(f"{path}:{lineno}: non-numeric value") from None
    if not rows:
        raise SensorDataError(f"{path}: no poses")
    a = np.asarray(rows)
    cov = None
    if all(c is not None for c in covs):
        cov = np.zeros((len(rows), 6, 6))
        u = np.asarray(covs)
        cov[:, _IU[0], _IU[1]] = u
        cov[:, _IU[1], _IU[0]] = u
    q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
    return Trajectory.from_positions_quats(a[:, 0], a[:, 1:4], q, covariance=cov, ids=np.asarray(ids))


def track_geojson(traj: Trajectory, frame: LocalFrame, name: str, usbl_ne: np.ndarray | None = None,
                  usbl_outlier: np.ndarray | None = None, max_points: int = 20000) -> dict:
    """GeoJSON FeatureCollection: the track (LineString lon/lat) and the USBL fixes (Points)."""
    p = traj.positions_xyz
    step = max(1, len(p) // max_points)
    lat, lon = frame.to_lat_lon(p[::step, 0], p[::step, 1])
    feats = [{"type": "Feature", "properties": {"name": name, "kind": "track", "n_poses": len(traj),
                                                "start_stamp_s": float(traj.stamp_s[0]),
                                                "end_stamp_s": float(traj.stamp_s[-1])},
              "geometry": {"type": "LineString", "coordinates": [[round(float(a), 9), round(float(b), 9)]
                                                                 for a, b in zip(lon, lat)]}}]
    if usbl_ne is not None and len(usbl_ne):
        ulat, ulon = frame.to_lat_lon(usbl_ne[:, 0], usbl_ne[:, 1])
        out = np.zeros(len(usbl_ne), bool) if usbl_outlier is None else usbl_outlier
        for a, b, o in zip(ulon, ulat, out):
            feats.append({"type": "Feature", "properties": {"kind": "usbl_fix", "outlier": bool(o)},
                          "geometry": {"type": "Point", "coordinates": [round(float(a), 9), round(float(b), 9)]}})
    return {"type": "FeatureCollection", "features": feats}


def usbl_north_east(nav) -> np.ndarray | None:
    """The USBL fixes' north and east (m, local frame) of NavMeasurements, None without USBL: the GeoJSON's points."""
    return None if nav.usbl is None else np.asarray(nav.usbl.position_ned_m)[:, :2]


def write_solution(dive, name: str, camera: Trajectory, body: Trajectory | None,
                   left: list[str] | None = None, right: list[str] | None = None,
                   altitude_m: np.ndarray | None = None, usbl_ne: np.ndarray | None = None,
                   usbl_outlier: np.ndarray | None = None, stats: dict | None = None) -> list[Path]:
    """Write every format of the trajectory product `name` of a pipeline.dive.Dive; returns the paths written."""
    from core.formats.acfr_pose import write_stereo_pose_est, write_vehicle_pose_est

    frame = dive.local_frame
    out = []
    write_tum(dive.trajectory(name, "tum"), camera)
    out.append(dive.trajectory(name, "tum"))
    write_trajectory_csv(dive.trajectory(name, "csv"), camera, frame)
    out.append(dive.trajectory(name, "csv"))
    alt = np.zeros(len(camera)) if altitude_m is None else altitude_m
    if left is not None and right is not None and len(left) == len(camera):
        write_stereo_pose_est(dive.trajectory(name, "stereo_pose_est"), camera, left, right, alt, frame,
                              stats=stats)
        out.append(dive.trajectory(name, "stereo_pose_est"))
    if body is not None:
        balt = np.interp(body.stamp_s, camera.stamp_s, alt) if len(camera) else np.zeros(len(body))
        write_vehicle_pose_est(dive.trajectory(name, "vehicle_pose_est"), body, balt, frame, stats=stats)
        out.append(dive.trajectory(name, "vehicle_pose_est"))
        from core.formats.oplab import write_oplab_nav_csv

        write_oplab_nav_csv(dive.trajectory(name, "nav_standard"), body, frame, balt)
        out.append(dive.trajectory(name, "nav_standard"))
    gj = track_geojson(camera, frame, name, usbl_ne, usbl_outlier)
    atomic_write_text(dive.trajectory(name, "geojson"), json.dumps(gj) + "\n")
    out.append(dive.trajectory(name, "geojson"))
    return out


def write_dive_solution(dive, name: str, camera: Trajectory, body: Trajectory | None,
                        stats: dict | None = None) -> list[str]:
    """`write_solution` of a camera trajectory at the dive's image pairs, with the DVL altitude at each pose (0 where
    the DVL gives none) and the dive's USBL fixes; returns the paths written, relative to the products folder."""
    nav = dive.nav
    alt = np.nan_to_num(nav.dvl.altitude_at(camera.stamp_s, extrapolate=True), nan=0.0)
    paths = write_solution(dive, name, camera, body, nav.images.left, nav.images.right, alt, usbl_north_east(nav),
                           None, stats=stats)
    return [str(p.relative_to(dive.products)) for p in paths]
