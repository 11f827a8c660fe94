"""oplab_pipeline dives (University of Southampton): mission.yaml, vehicle.yaml, nav_standard.json, processed CSVs.

A dive folder as oplab lays it out (../shared/formats/ACFR.md section 7, oplab's docs/file_format_definitions.md):

    mission.yaml            version, origin (latitude, longitude), the sensor nodes (velocity, orientation, depth,
                            altitude, usbl: format, filepath, filename, timeoffset) and `image` (format, cameras:
                            name, type, path; timeoffset)
    vehicle.yaml            lever arms per sensor (pipeline.inspect_dive.read_vehicle_yaml reads them)
    nav/nav_standard.json   what `auv_nav parse` makes of the raw logs: a JSON array of measurement records
                            {epoch_timestamp, class, sensor, frame, category, data: [{key: value}, ...]}
    <camera path>/...       images; `acfr_standard` names (PR_..._LC16.tif) pair by their times, any other names
                            pair by nav_standard.json's image records (camera1/camera2: epoch_timestamp, filename)
    calibration YAML        OpenCV FileStorage with left/right/extrinsics (core.formats.opencv_yaml reads it)

nav_standard.json records used: velocity/body (x/y/z_velocity, m/s, vehicle axes: oplab has already turned the DVL's
mounting out of them), orientation (heading, roll, pitch in deg, the vehicle's), depth (m), altitude (m) and usbl
(data_target northings/eastings/depth, data_ship northings/eastings). Others (inertial velocity, tide, payloads)
are counted and not used. A record that is not valid JSON or lacks a number is skipped and counted with its line;
a file most of whose records are bad is unreadable.

Writer: `write_oplab_nav_csv` writes a trajectory as oplab's processed vehicle CSV (`auv_dr_centre.csv` layout:
Timestamp, Northing [m], Easting [m], Depth [m], Roll [deg], Pitch [deg], Heading [deg], Altitude [m],
Latitude [deg], Longitude [deg], then 1-sigma columns when the trajectory has covariances);
`read_oplab_nav_csv` reads it back.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.atomic import atomic_open
from core.errors import DiveLayoutError, SensorDataError
from core.measurements import (DepthSamples, DvlSamples, ImagePairs, NavMeasurements, ReadReport, UsblFixes)

logger = logging.getLogger(__name__)

NAV_STANDARD = "nav/nav_standard.json"
SENSOR_NODES = ("velocity", "orientation", "depth", "altitude", "usbl", "tide")
CSV_HEADER = ["Timestamp", "Northing [m]", "Easting [m]", "Depth [m]", "Roll [deg]", "Pitch [deg]", "Heading [deg]",
              "Altitude [m]", "Latitude [deg]", "Longitude [deg]"]
STD_HEADER = ["x_std [m]", "y_std [m]", "z_std [m]", "roll_std [deg]", "pitch_std [deg]", "yaw_std [deg]"]
MAX_BAD_FRACTION = 0.5


# ------------------------------------------------------------------------------------------------ mission.yaml

@dataclass
class Camera:
    name: str
    path: str
    type: str = ""


@dataclass
class Mission:
    path: Path
    version: int
    latitude_deg: float
    longitude_deg: float
    nodes: dict[str, dict] = field(default_factory=dict)
    image_format: str = ""
    cameras: list[Camera] = field(default_factory=list)
    image_timeoffset_s: float = 0.0


def _load_yaml(path: Path):
    import yaml

    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except FileNotFoundError:
        raise DiveLayoutError(f"{path}: no such file") from None
    except OSError as e:
        raise DiveLayoutError(f"{path}: cannot be read ({e.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise DiveLayoutError(f"{path}{f':{mark.line + 1}' if mark else ''}: not valid YAML "
                              f"({getattr(e, 'problem', e)})") from None


def read_mission_yaml(path: str | os.PathLike) -> Mission:
    """An oplab mission.yaml (versions 0 and 1): origin, sensor nodes and cameras; DiveLayoutError naming the key
    that is missing or not a number."""
    path = Path(path)
    data = _load_yaml(path)
    if not isinstance(data, dict):
        raise DiveLayoutError(f"{path}: expected a mapping (origin, velocity, orientation, depth, image, ...)")
    origin = data.get("origin")
    if not isinstance(origin, dict):
        raise DiveLayoutError(f"{path}: no origin node (latitude, longitude)")
    try:
        lat, lon = float(origin["latitude"]), float(origin["longitude"])
    except KeyError as e:
        raise DiveLayoutError(f"{path}: origin has no {e.args[0]}") from None
    except (TypeError, ValueError):
        raise DiveLayoutError(f"{path}: origin latitude/longitude are not numbers") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise DiveLayoutError(f"{path}: origin {lat}, {lon} is not a latitude/longitude")
    try:
        version = int(data.get("version", 0) or 0)
    except (TypeError, ValueError):
        raise DiveLayoutError(f"{path}: version {str(data.get('version'))[:20]!r} is not an integer (0 or 1)") \
            from None
    m = Mission(path, version, lat, lon)
    for k in SENSOR_NODES:
        if isinstance(data.get(k), dict):
            m.nodes[k] = data[k]
    image = data.get("image")
    if isinstance(image, dict):
        m.image_format = str(image.get("format", ""))
        try:
            m.image_timeoffset_s = float(image.get("timeoffset", 0.0) or 0.0)
        except (TypeError, ValueError):
            raise DiveLayoutError(f"{path}: image.timeoffset is not a number") from None
        if isinstance(image.get("cameras"), list):  # version 1
            for i, c in enumerate(image["cameras"]):
                if not isinstance(c, dict) or "path" not in c:
                    raise DiveLayoutError(f"{path}: image.cameras[{i}] has no path")
                m.cameras.append(Camera(str(c.get("name", f"camera{i + 1}")), str(c["path"]), str(c.get("type", ""))))
        elif "filepath" in image:  # version 0: one folder, camera1/camera2 names
            for k in ("camera1", "camera2"):
                if k in image:
                    m.cameras.append(Camera(str(image[k]), str(image["filepath"])))
    return m


def image_layout(mission: Mission) -> tuple[str, list[str]]:
    """(images.folder relative to the dive, [each camera's folder relative to it]) for the first two cameras."""
    paths = [c.path.strip("/").rstrip("/") for c in mission.cameras[:2]]
    if not paths:
        return "images", []
    common = os.path.commonpath(paths) if len(paths) > 1 else paths[0]
    return common or ".", [os.path.relpath(p, common) if common else p for p in paths]


# ------------------------------------------------------------------------------------------------ nav_standard

_RECORD_START = re.compile(r'\{\s*"epoch_timestamp"')


def iter_nav_standard(path: Path, report: ReadReport):
    """(line, record) for each record of a nav_standard.json array; a record that is not JSON is counted and
    skipped (the parser picks up at the next `{"epoch_timestamp"`), so one bad record is not fatal."""
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such file (oplab nav_standard.json: `auv_nav parse` writes it)") from None
    dec = json.JSONDecoder()
    i = text.find("[")
    if i < 0:
        raise SensorDataError(f"{path}:1: expected a JSON array of records")
    i += 1
    n = len(text)
    while i < n:
        while i < n and text[i] in " \t\r\n,":
            i += 1
        if i >= n or text[i] == "]":
            break
        line = text.count("\n", 0, i) + 1
        try:
            rec, j = dec.raw_decode(text, i)
        except json.JSONDecodeError:
            report.add("malformed nav_standard record (not JSON; skipped)", f"{path}:{line}")
            m = _RECORD_START.search(text, i + 1)
            if not m:
                break
            i = m.start()
            continue
        yield line, rec
        i = j


def _merged(items) -> dict:
    out: dict = {}
    if isinstance(items, list):
        for d in items:
            if isinstance(d, dict):
                out.update(d)
    elif isinstance(items, dict):
        out.update(items)
    return out


def _f(d: dict, key: str) -> float:
    if key not in d:
        raise KeyError(key)
    v = float(d[key])
    if not math.isfinite(v):
        raise ValueError(f"{key} is not finite")
    return v


def read_nav_standard(path: str | os.PathLike, time_offset_s: dict | None = None,
                      cameras: tuple[str, str] = ("camera1", "camera2")):
    """Rows per stream from a nav_standard.json: (dvl, altitude, depth, orientation, usbl, images, report).

    dvl rows (t, vx, vy, vz); altitude (t, alt); depth (t, d); orientation (t, roll, pitch, heading deg);
    usbl (t, n, e, d, ship n, ship e); images {camera: [(t, filename)]} for the two named cameras."""
    path = Path(path)
    off = time_offset_s or {}
    report = ReadReport()
    rows: dict[str, list] = {k: [] for k in ("dvl", "altitude", "depth", "orientation", "usbl")}
    images: dict[str, list] = {c: [] for c in cameras}
    n = bad = 0
    first = ""
    for line, rec in iter_nav_standard(path, report):
        n += 1
        where = f"{path}:{line}"
        if not isinstance(rec, dict):
            bad += 1
            report.add("malformed nav_standard record (not an object)", where)
            continue
        cat = rec.get("category")
        try:
            t0 = float(rec["epoch_timestamp"])
            if not math.isfinite(t0) or t0 <= 0:
                raise ValueError("epoch_timestamp is not a positive epoch time")
            got: list[tuple[str, tuple]] = []
            if cat == "velocity" and rec.get("frame", "body") == "body":
                d = _merged(rec.get("data"))
                t = float(rec.get("epoch_timestamp_dvl", t0))
                got.append(("dvl", (t + off.get("dvl", 0.0), _f(d, "x_velocity"), _f(d, "y_velocity"),
                                    _f(d, "z_velocity"))))
            elif cat == "orientation":
                d = _merged(rec.get("data"))
                got.append(("orientation", (t0 + off.get("attitude", 0.0), _f(d, "roll"), _f(d, "pitch"),
                                            _f(d, "heading"))))
            elif cat == "depth":
                d = _merged(rec.get("data"))
                t = float(rec.get("epoch_timestamp_depth", t0))
                got.append(("depth", (t + off.get("depth", 0.0), _f(d, "depth"))))
            elif cat == "altitude":
                d = _merged(rec.get("data"))
                t = float(rec.get("epoch_timestamp_dvl", t0))
                got.append(("altitude", (t + off.get("dvl", 0.0), _f(d, "altitude"))))
            elif cat == "usbl":
                d = _merged(rec.get("data_target"))
                sh = _merged(rec.get("data_ship"))
                got.append(("usbl", (t0 + off.get("usbl", 0.0), _f(d, "northings"), _f(d, "eastings"),
                                     _f(d, "depth"), float(sh.get("northings", math.nan)),
                                     float(sh.get("eastings", math.nan)))))
            elif cat == "image":
                for c in cameras:
                    for e in rec.get(c, []) or []:
                        got.append((c, (float(e["epoch_timestamp"]) + off.get("images", 0.0), str(e["filename"]))))
            else:
                report.add(f"nav_standard category {str(cat)[:30]}/{str(rec.get('frame', ''))[:20]} (not used)", where)
                continue
        except (KeyError, TypeError, ValueError) as e:
            bad += 1
            what = f"no {e.args[0]}" if isinstance(e, KeyError) else str(e)
            report.add(f"malformed nav_standard {str(cat)[:30]} record (skipped)", where)
            first = first or f"line {line}: {what}"
            continue
        for k, row in got:
            (images if k in images else rows)[k].append(row)
    bad += report.counts.get("malformed nav_standard record (not JSON; skipped)", 0)
    if n + bad == 0:
        raise SensorDataError(f"{path}: no records")
    if bad > MAX_BAD_FRACTION * (n + report.counts.get("malformed nav_standard record (not JSON; skipped)", 0)):
        raise SensorDataError(f"{path}: unreadable: {bad} of {n} records are malformed (first {first or 'not JSON'})")
    return rows, images, report


def nearest_within(stamps: np.ndarray, values: np.ndarray, at: np.ndarray, tol_s: float) -> np.ndarray:
    """values[k] of the stamp nearest each of `at` (stamps sorted), NaN where none lies within tol_s: a DVL's
    altitude for its ping, which it reports at the same time in another message or record."""
    out = np.full(len(at), np.nan)
    if len(stamps) == 0 or len(at) == 0:
        return out
    k = np.clip(np.searchsorted(stamps, at), 1, len(stamps) - 1) if len(stamps) > 1 else np.zeros(len(at), int)
    if len(stamps) > 1:
        k = np.where(np.abs(stamps[k - 1] - at) <= np.abs(stamps[k] - at), k - 1, k)
    near = np.abs(stamps[k] - at) <= tol_s
    out[near] = values[k[near]]
    return out


def _sorted(rows: list, ncol: int, label: str, report: ReadReport, where: str) -> np.ndarray:
    a = np.asarray(rows, dtype=float).reshape(-1, ncol)
    for _ in range(int(np.sum(np.diff(a[:, 0]) < 0)) if len(a) > 1 else 0):
        report.add(f"backwards stamp ({label})", where)
    a = a[np.argsort(a[:, 0], kind="stable")]
    if len(a) > 1:
        keep = np.r_[True, np.diff(a[:, 0]) > 0]
        for _ in range(int((~keep).sum())):
            report.add(f"duplicate stamp ({label})", where)
        a = a[keep]
    return a


def nav_standard_path(dive_root: Path, spec) -> Path:
    files = list(spec.nav.files)
    js = [f for f in files if f.endswith(".json")]
    return Path(dive_root) / (js[0] if js else NAV_STANDARD)


def mission_path(dive_root: Path, spec) -> Path:
    files = [f for f in spec.nav.files if f.endswith((".yaml", ".yml"))]
    return Path(dive_root) / (files[0] if files else "mission.yaml")


def read_oplab_nav(dive_root: str | os.PathLike, spec) -> tuple[NavMeasurements, ReadReport]:
    """The navigation and image pairs of an oplab dive as dive.yaml describes it (nav.files: mission.yaml and
    nav_standard.json)."""
    from core.formats.acfr_raw import attitude_from_degrees
    from core.formats.acfr_images import is_acfr_image_name, pair_images, parse_acfr_image_name

    root = Path(dive_root)
    to = spec.time_offsets_s
    off = {"dvl": to.dvl, "depth": to.depth, "attitude": to.attitude, "usbl": to.usbl, "images": to.images}
    mission = read_mission_yaml(mission_path(root, spec))
    js = nav_standard_path(root, spec)
    rows, recs, report = read_nav_standard(js, off)
    w = str(js)
    dvl = _sorted(rows["dvl"], 4, "velocity", report, w)
    alt_rows = _sorted(rows["altitude"], 2, "altitude", report, w)
    alt = nearest_within(alt_rows[:, 0], alt_rows[:, 1], dvl[:, 0], 0.005)
    alt[~(alt > 0)] = np.nan
    dvl_s = DvlSamples(dvl[:, 0].copy(), dvl[:, 1:4].copy(), alt, np.ones(len(dvl), bool))
    dep = _sorted(rows["depth"], 2, "depth", report, w)
    depth = DepthSamples(dep[:, 0].copy(), dep[:, 1].copy())
    att = _sorted(rows["orientation"], 4, "orientation", report, w)
    attitude = attitude_from_degrees(att, "oplab", None)
    usbl = None
    if rows["usbl"]:
        u = _sorted(rows["usbl"], 6, "usbl", report, w)
        usbl = UsblFixes(u[:, 0].copy(), u[:, 1:4].copy(), u[:, 4:6].copy(), np.full(len(u), np.nan),
                         np.full(len(u), np.nan))
    folder, sub = image_layout(mission)
    images = None
    cams = ("camera1", "camera2")
    max_dt = spec.images.max_pair_dt_s
    if all(recs[c] for c in cams) and len(sub) == 2:
        # names from the image records, paired by their stamps
        stamps, real = {}, {}
        for side, c, s in (("L", cams[0], sub[0]), ("R", cams[1], sub[1])):
            for t, fn in recs[c]:
                key = f"{len(stamps)}_{side}.x"
                stamps[key] = t
                real[key] = (Path(s) / Path(fn).name).as_posix() if s != "." else Path(fn).name
        pairs, unpaired = pair_images(list(stamps), max_dt, stamps_s=stamps)
        for k in unpaired:
            report.add("unpaired image", real[k])
        images = ImagePairs(pairs.stamp_s, [real[k] for k in pairs.left], [real[k] for k in pairs.right])
    elif sub:
        # acfr_standard names in the cameras' folders (both cameras may share one)
        names, stamps = [], {}
        for s in dict.fromkeys(sub):
            d = root / folder / s
            if not d.is_dir():
                report.add("camera folder of mission.yaml not found", str(d))
                continue
            for p in sorted(d.iterdir()):
                rel = (Path(s) / p.name).as_posix() if s != "." else p.name
                if not p.is_file():
                    continue
                if is_acfr_image_name(p.name):
                    names.append(rel)
                    stamps[rel] = parse_acfr_image_name(p.name)[0] + off["images"]
                elif p.suffix.lower() in (".tif", ".tiff", ".png", ".jpg", ".jpeg"):
                    report.add("image name not in acfr_standard layout (ignored)", str(p))
        if names:
            pairs, unpaired = pair_images(names, max_dt, stamps_s=stamps)
            for k in unpaired:
                report.add("unpaired image", k)
            images = pairs
    nav = NavMeasurements(dvl_s, depth, attitude, usbl, None, images, report)
    return nav, report


def nav_standard_records(nav: NavMeasurements, left_names=None, right_names=None, right_stamps=None,
                         sensor: str = "seafloor") -> list[dict]:
    """nav_standard.json records of NavMeasurements (DVL velocities in vehicle axes), sorted by time (the writer)."""
    recs: list[tuple[float, int, dict]] = []
    d = nav.dvl
    for t, v, a, ok in zip(d.stamp_s, d.velocity_body_mps, d.altitude_m, d.valid):
        if not ok or not np.all(np.isfinite(v)):
            continue  # oplab's parsers drop pings without bottom lock
        recs.append((t, 0, {"epoch_timestamp": float(t), "epoch_timestamp_dvl": float(t), "class": "measurement",
                            "sensor": sensor, "frame": "body", "category": "velocity",
                            "data": [{"x_velocity": float(v[0]), "x_velocity_std": 0.002},
                                     {"y_velocity": float(v[1]), "y_velocity_std": 0.002},
                                     {"z_velocity": float(v[2]), "z_velocity_std": 0.002}]}))
        if np.isfinite(a) and a > 0:
            recs.append((t, 1, {"epoch_timestamp": float(t), "epoch_timestamp_dvl": float(t), "class": "measurement",
                                "sensor": sensor, "frame": "body", "category": "altitude",
                                "data": [{"altitude": float(a), "altitude_std": 0.01},
                                         {"sound_velocity": 1500.0, "sound_velocity_correction": 0.0}]}))
    for t, z in zip(nav.depth.stamp_s, nav.depth.depth_m):
        recs.append((t, 2, {"epoch_timestamp": float(t), "epoch_timestamp_depth": float(t), "class": "measurement",
                            "sensor": sensor, "frame": "inertial", "category": "depth",
                            "data": [{"depth": float(z), "depth_std": 0.01}]}))
    a = nav.attitude
    for t, r, p, h in zip(a.stamp_s, a.roll_rad, a.pitch_rad, a.heading_rad):
        recs.append((t, 3, {"epoch_timestamp": float(t), "class": "measurement", "sensor": sensor, "frame": "body",
                            "category": "orientation",
                            "data": [{"heading": float(np.degrees(h)) % 360.0, "heading_std": 0.1},
                                     {"roll": float(np.degrees(r)), "roll_std": 0.05},
                                     {"pitch": float(np.degrees(p)), "pitch_std": 0.05}]}))
    if nav.usbl is not None:
        u = nav.usbl
        for i, t in enumerate(u.stamp_s):
            n, e, z = (float(x) for x in u.position_ned_m[i])
            sn, se = (float(x) for x in u.ship_ne_m[i])
            rec = {"epoch_timestamp": float(t), "class": "measurement", "sensor": sensor, "frame": "inertial",
                   "category": "usbl",
                   "data_target": [{"northings": n, "northings_std": 1.0}, {"eastings": e, "eastings_std": 1.0},
                                   {"depth": z, "depth_std": 1.0}]}
            if math.isfinite(sn) and math.isfinite(se):
                rec["data_ship"] = [{"northings": sn}, {"eastings": se}]
            recs.append((t, 4, rec))
    if left_names is not None and nav.images is not None:
        im = nav.images
        for i, t in enumerate(im.stamp_s):
            tr = float(right_stamps[i]) if right_stamps is not None else float(t)
            recs.append((t, 5, {"epoch_timestamp": float(t), "class": "measurement", "sensor": sensor,
                                "frame": "body", "category": "image",
                                "camera1": [{"epoch_timestamp": float(t), "filename": left_names[i]}],
                                "camera2": [{"epoch_timestamp": tr, "filename": right_names[i]}]}))
    recs.sort(key=lambda r: (r[0], r[1]))
    return [r for _, _, r in recs]


def write_nav_standard(path: str | os.PathLike, records: list[dict]) -> None:
    """A nav_standard.json array, one record per line (atomically)."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write("[\n")
        for i, r in enumerate(records):
            f.write(json.dumps(r) + (",\n" if i < len(records) - 1 else "\n"))
        f.write("]\n")


# ------------------------------------------------------------------------------------------------ processed CSV

def write_oplab_nav_csv(path: str | os.PathLike, body, frame, altitude_m: np.ndarray | None = None) -> None:
    """A body (vehicle) trajectory as oplab's processed vehicle CSV (module doc), atomically. `frame`: the dive's
    core.geo.LocalFrame for the latitude/longitude columns; 1-sigma columns when `body` has covariances (GTSAM
    tangent order: rotation rad, then translation m, in the body frame)."""
    from core.frames import matrix_to_rpy

    p = body.positions_xyz
    lat, lon = frame.to_lat_lon(p[:, 0], p[:, 1]) if len(body) else (np.zeros(0), np.zeros(0))
    alt = np.zeros(len(body)) if altitude_m is None else np.nan_to_num(np.asarray(altitude_m, float), nan=0.0)
    cov = body.covariance
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(", ".join(CSV_HEADER + (STD_HEADER if cov is not None else [])) + "\n")
        for k in range(len(body)):
            r, pi, y = np.degrees(matrix_to_rpy(body.world_T_x[k, :3, :3]))
            row = [f"{body.stamp_s[k]:.6f}", *(f"{v:.6f}" for v in p[k]), f"{r:.5f}", f"{pi:.5f}",
                   f"{np.mod(y, 360.0):.5f}", f"{alt[k]:.4f}", f"{lat[k]:.9f}", f"{lon[k]:.9f}"]
            if cov is not None:
                sd = np.sqrt(np.clip(np.diag(cov[k]), 0, None))
                row += [f"{v:.6f}" for v in sd[3:]] + [f"{np.degrees(v):.6f}" for v in sd[:3]]
            f.write(",".join(row) + "\n")


def read_oplab_nav_csv(path: str | os.PathLike, report: ReadReport | None = None):
    """A processed oplab vehicle CSV -> (Trajectory of world_T_body, altitude_m). Columns by header name; a
    malformed row is skipped and counted with its line; SensorDataError when the header lacks a column."""
    from core.frames import rpy_to_matrix
    from core.trajectory import Trajectory

    path = Path(path)
    report = report if report is not None else ReadReport()
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such file") from None
    if not lines:
        raise SensorDataError(f"{path}: empty; expected the header {', '.join(CSV_HEADER[:7])}, ...")
    header = [h.strip() for h in lines[0].split(",")]
    need = CSV_HEADER[:8]
    missing = [h for h in need if h not in header]
    if missing:
        raise SensorDataError(f"{path}:1: header lacks {', '.join(missing)}")
    idx = [header.index(h) for h in need]
    rows = []
    for lineno, ln in enumerate(lines[1:], 2):
        if not ln.strip():
            continue
        cells = ln.split(",")
        try:
            vals = [float(cells[i]) for i in idx]
            if not all(math.isfinite(v) for v in vals):
                raise ValueError
        except (ValueError, IndexError):
            report.add("malformed oplab CSV row (skipped)", f"{path}:{lineno}")
            continue
        rows.append(vals)
    if not rows:
        raise SensorDataError(f"{path}: no usable rows")
    a = np.asarray(rows)
    T = np.tile(np.eye(4), (len(a), 1, 1))
    for k, (_, n, e, d, r, p, h, _) in enumerate(a):
        T[k, :3, :3] = rpy_to_matrix(*np.radians([r, p, h]))
        T[k, :3, 3] = (n, e, d)
    return Trajectory(a[:, 0].copy(), T), a[:, 7].copy()
