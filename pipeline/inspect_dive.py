"""What a folder of raw dive data holds (`seafloor init`) and whether a dive is usable (`seafloor check`).

Both only read the dive folder; `init` writes the one new file dive.yaml (never over an existing one without
force), into the dive or, for a read-only dive, into the products folder (`--out`); `check` writes nothing.
Neither may fail on what the raw files hold: bad bytes become counted problems, escaped text, or a SeafloorError.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import DiveLayoutError, SeafloorError

logger = logging.getLogger(__name__)

_SKIP_DIRS = {"products", "truth", ".git", "__pycache__"}
_ACFR_IMAGE_DIR = re.compile(r"^i\d{8}_\d{6}(_cv)?$")


# --------------------------------------------------------------------------------------------------- detection

@dataclass
class Detection:
    """What `detect_dive` found, with a note per decision for the dive.yaml comments."""

    root: Path
    nav_format: str | None = None
    nav_files: list[str] = field(default_factory=list)
    images_format: str | None = None
    images_folder: str | None = None
    n_images: int = 0
    calibration_format: str | None = None
    calibration_file: str | None = None
    origin: tuple[float, float] | None = None
    origin_source: str = ""
    attitude_sources: dict[str, int] = field(default_factory=dict)
    labels: dict[str, int] = field(default_factory=dict)
    vehicle: "VehicleArms | None" = None
    levels: "ImageLevels | None" = None
    notes: list[str] = field(default_factory=list)
    ros: dict[str, str] = field(default_factory=dict)  # dive.yaml's ros section (a bag dive)
    bayer: str = "RGGB"
    image_names: list[str] = field(default_factory=list)  # images to measure the levels on, when not a folder's
    time_offset_images: float = 0.0


def _walk(root: Path, max_depth: int = 3, skip: tuple[Path, ...] = ()):
    """Files and folders under root, breadth-first, skipping products/ truth/, hidden folders and `skip`."""
    stack = [(root, 0)]
    while stack:
        d, depth = stack.pop(0)
        try:
            entries = sorted(d.iterdir())
        except OSError:
            continue
        for p in entries:
            if p.is_dir():
                if p.name in _SKIP_DIRS or p.name.startswith(".") or depth + 1 > max_depth or p in skip:
                    continue
                yield p
                stack.append((p, depth + 1))
            else:
                yield p


def _rel(p: Path, root: Path) -> str:
    return p.relative_to(root).as_posix()


def _scan_labels(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                head = line.split(None, 1)[0] if line.strip() else ""
                if ":" in head:
                    lab = head.split(":", 1)[0]
                    counts[lab] = counts.get(lab, 0) + 1
    except OSError as e:
        logger.warning("%s: cannot be read (%s)", path, e.strerror)
    return counts


def printable(text: str, limit: int = 200) -> str:
    """`text` with every character YAML (or a terminal) would choke on escaped: safe inside a # comment."""
    out = "".join(c if c.isprintable() else c.encode("unicode_escape", "backslashreplace").decode("ascii")
                  for c in str(text)[:limit])
    return out + ("..." if len(str(text)) > limit else "")


def _label_summary(labels: dict[str, int], limit: int = 12) -> str:
    """`LABEL count` for the labels a reader knows, then the others (a binary log can make thousands)."""
    from core.formats.acfr_raw import KNOWN_LABELS

    known = sorted((k, v) for k, v in labels.items() if k in KNOWN_LABELS)
    other = sorted(((k, v) for k, v in labels.items() if k not in KNOWN_LABELS), key=lambda kv: -kv[1])
    parts = [f"{k} {v}" for k, v in known] + [f"{printable(k, 20)} {v}" for k, v in other[:limit]]
    if len(other) > limit:
        parts.append(f"and {len(other) - limit} other labels ({sum(v for _, v in other[limit:])} lines)")
    return ", ".join(parts) or "none"


def read_mission_cfg(path: Path) -> tuple[float, float] | None:
    """(lat, lon) from an ACFR mission.cfg's MAG_VAR_LAT / MAG_VAR_LNG, or None."""
    vals: dict[str, float] = {}
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        toks = line.replace("=", " ").split()
        if len(toks) >= 2 and toks[0].upper() in ("MAG_VAR_LAT", "MAG_VAR_LNG"):
            try:
                vals[toks[0].upper()] = float(toks[1].strip('"'))
            except ValueError:
                pass
    lat, lon = vals.get("MAG_VAR_LAT", math.nan), vals.get("MAG_VAR_LNG", math.nan)
    return (lat, lon) if _valid_latlon(lat, lon) else None


def _valid_latlon(lat: float, lon: float) -> bool:
    return math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180


def _first_gps_latlon(paths: list[Path]) -> tuple[float, float] | None:
    for p in paths:
        try:
            with open(p, encoding="utf-8", errors="replace") as f:
                for line in f:
                    if line.startswith("GPS_FIX"):
                        kv = dict(re.findall(r"(lat|lon):\s*(-?\d+(?:\.\d*)?)", line))
                        if "lat" in kv and "lon" in kv and _valid_latlon(float(kv["lat"]), float(kv["lon"])):
                            return float(kv["lat"]), float(kv["lon"])
        except OSError:
            continue
    return None


def _native_image_folder(images_csv: Path, dirs: list[Path]) -> Path:
    """The folder holding the first left image that images.csv names (else the csv's own folder)."""
    import csv

    try:
        with open(images_csv, encoding="utf-8", errors="replace", newline="") as f:
            rows = [r for r in csv.reader(line.replace("\0", "") for line in f)
                    if r and not r[0].lstrip().startswith("#")]
    except (OSError, csv.Error):
        return images_csv.parent
    if len(rows) >= 2 and "left" in rows[0] and len(rows[1]) > rows[0].index("left"):
        name = rows[1][rows[0].index("left")].strip()
        for d in dirs:
            try:
                if name and (d / name).is_file():
                    return d
            except (OSError, ValueError):
                continue
    return images_csv.parent


def detect_dive(root: str | Path, origin: tuple[float, float] | None = None, *, out: str | Path | None = None,
                vehicle: str | Path | None = None) -> Detection:
    """Look through a raw dive folder: navigation logs, image folder, calibration, origin, vehicle.yaml.

    `out`: a products folder inside the dive, not to be searched. `vehicle`: an oplab vehicle.yaml to use instead
    of the one in the dive or beside it.
    """
    from core.formats.acfr_images import is_acfr_image_name
    from core.formats.load import list_image_files

    root = Path(root).resolve()
    if not root.is_dir():
        raise DiveLayoutError(f"{root}: no such folder")
    det = Detection(root)
    files = list(_walk(root, skip=(Path(out).resolve(),) if out else ()))
    if not any(p.is_file() and p.name.endswith(".RAW.auv") for p in files):
        # other vehicles' layouts (pipeline/detect_other.py): an oplab dive, or ROS bags
        from pipeline.detect_other import detect_oplab, detect_rosbag

        if detect_oplab(det, files, root, origin, vehicle) or detect_rosbag(det, files, root, origin):
            return det
    # Navigation: ACFR logs first, then the native CSV folder.
    raws = [p for p in files if p.is_file() and p.name.endswith(".RAW.auv")]
    combined = [p for p in raws if p.name.lower().startswith("combined")]
    if combined and len(combined) < len(raws):  # a combined log already interlaces the others
        det.notes.append(f"nav: using {', '.join(p.name for p in combined)}, not the other {len(raws) - len(combined)}"
                         " .RAW.auv file(s) it combines; REVIEW nav.files")
        raws = combined
    if raws:
        det.nav_format = "acfr_raw"
        det.nav_files = [_rel(p, root) for p in raws]
        for p in raws:
            for k, v in _scan_labels(p).items():
                det.labels[k] = det.labels.get(k, 0) + v
        det.attitude_sources = {k: det.labels[k] for k in ("PHINS_COMPASS", "3DM", "RDI") if k in det.labels}
        det.notes.append(f"nav: {len(raws)} ACFR log(s); lines: {_label_summary(det.labels)}")
    else:
        native = [p for p in files if p.is_dir() and all((p / f).exists() for f in ("dvl.csv", "depth.csv",
                                                                                      "attitude.csv"))]
        if (root / "dvl.csv").exists() and (root / "depth.csv").exists():
            native.insert(0, root)
        if native:
            det.nav_format = "native"
            det.nav_files = [_rel(native[0], root) if native[0] != root else "."]
            det.notes.append(f"nav: native CSV folder {det.nav_files[0]}")
        else:
            det.notes.append("nav: found no *.RAW.auv log and no native dvl.csv/depth.csv/attitude.csv folder")
    # Images: ACFR i<date>_<time>[_cv]/ folders, preferring _cv, then any folder with ACFR names or images.csv.
    best: tuple[int, int, Path] | None = None
    for d in [root, *[p for p in files if p.is_dir()]]:
        names = list_image_files(d)
        n_acfr = sum(1 for n in names if is_acfr_image_name(n))
        if n_acfr == 0:
            continue
        score = (2 if d.name.endswith("_cv") and _ACFR_IMAGE_DIR.match(d.name) else
                 1 if _ACFR_IMAGE_DIR.match(d.name) else 0)
        if best is None or (score, n_acfr) > (best[0], best[1]):
            best = (score, n_acfr, d)
    if best is not None:
        det.images_format = "acfr"
        det.images_folder = _rel(best[2], root) if best[2] != root else "."
        det.n_images = best[1]
        det.notes.append(f"images: {best[1]} ACFR-named images in {det.images_folder}")
    else:
        csvs = [p for p in files if p.is_file() and p.name == "images.csv"]
        if csvs:
            det.images_format = "native"
            folder = _native_image_folder(csvs[0], [root, *[p for p in files if p.is_dir()]])
            det.images_folder = _rel(folder, root) if folder != root else "."
            det.notes.append(f"images: native {_rel(csvs[0], root)}; image files in {det.images_folder}")
        else:
            det.notes.append("images: found no ACFR-named images (PR_YYYYMMDD_HHMMSS_mmm_LC16.tif) and no images.csv")
    # Calibration: ACFR .calib first, then an OpenCV stereo YAML/XML.
    calibs = [p for p in files if p.is_file() and p.suffix == ".calib"]
    if calibs:
        det.calibration_format, det.calibration_file = "acfr_calib", _rel(calibs[0], root)
        if len(calibs) > 1:
            det.notes.append(f"calibration: {len(calibs)} .calib files; took {det.calibration_file}")
    else:
        from core.formats.opencv_yaml import looks_like_stereo_yaml

        ymls = [p for p in files if p.is_file() and p.suffix.lower() in (".yaml", ".yml", ".xml")
                and p.name not in ("dive.yaml", "config.yaml", "mission.yaml", "vehicle.yaml")
                and looks_like_stereo_yaml(p)]
        if ymls:
            det.calibration_format, det.calibration_file = "opencv_yaml", _rel(ymls[0], root)
        else:
            det.notes.append("calibration: found no *.calib and no OpenCV stereo YAML")
    if det.calibration_file:
        det.notes.append(f"calibration: {det.calibration_format} {det.calibration_file}")
    # Origin: --origin, then mission.cfg, then the first GPS fix with lat/lon.
    if origin is not None:
        det.origin, det.origin_source = origin, "--origin"
    else:
        for p in files:
            if p.is_file() and p.name == "mission.cfg":
                o = read_mission_cfg(p)
                if o:
                    det.origin, det.origin_source = o, f"{_rel(p, root)} MAG_VAR_LAT/MAG_VAR_LNG"
                    break
        if det.origin is None and raws:
            o = _first_gps_latlon(raws)
            if o:
                det.origin, det.origin_source = o, "first GPS_FIX lat/lon of the log"
    # Lever arms: an oplab vehicle.yaml in the dive or beside it (shared by a cruise's dives).
    vpath = Path(vehicle) if vehicle else find_vehicle_yaml(root)
    if vpath is not None:
        try:
            det.vehicle = read_vehicle_yaml(vpath)
        except SeafloorError as e:
            if vehicle:  # asked for by name: its problem is the user's to fix
                raise
            det.notes.append(f"lever arms: {vpath} not used ({e}); defaults written, REVIEW")
            logger.warning("init: %s", e)
        else:
            det.notes.append(f"lever arms: from {vpath}")
            det.notes += [f"lever arms: {n}" for n in det.vehicle.notes]
    else:
        det.notes.append("lever arms: no vehicle.yaml in the dive or beside it; defaults written, REVIEW")
    return det


# ---------------------------------------------------------------------------------------------- vehicle.yaml

# dive.yaml lever arm <- oplab vehicle.yaml entry (camera1 is the left, colour, LC camera on ACFR vehicles).
VEHICLE_YAML_ENTRIES = {"body_T_dvl": "dvl", "body_T_depth": "depth", "body_T_attitude": "ins",
                        "body_T_usbl": "usbl", "body_T_cam_left": "camera1"}


@dataclass
class VehicleArms:
    """Lever arms read from an oplab vehicle.yaml, as dive.yaml's [x, y, z, roll, pitch, yaw] per lever arm."""

    path: Path
    arms: dict[str, list[float]] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)  # lever arm -> the vehicle.yaml entry it came from
    notes: list[str] = field(default_factory=list)
    kind: str = "vehicle.yaml"  # or "bag": a ROS bag's /tf_static


def find_vehicle_yaml(root: Path) -> Path | None:
    for p in (root / "vehicle.yaml", root.parent / "vehicle.yaml"):
        if p.is_file():
            return p
    return None


def read_vehicle_yaml(path: str | Path, camera: str = "camera1") -> VehicleArms:
    """dive.yaml lever arms from an oplab vehicle.yaml (v0 `x/y/z_offset`, v1+ `surge_m sway_m heave_m roll_deg
    pitch_deg yaw_deg`).

    oplab's mounting is vehicle_R_sensor = Rz(yaw) Ry(pitch) Rx(roll) in vehicle axes x forward, y starboard,
    z down: the convention of dive.yaml's body_T_sensor (core.frames.lever_arm_pose), so the six numbers
    carry over in the same order. Positions are taken relative to the file's `origin` entry (oplab's navigation
    reference), which becomes seafloor's body origin. `camera`: the left camera's entry (version 2 names cameras
    as mission.yaml does; camera1 is taken when that entry is absent).
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_bytes().decode("utf-8", errors="replace"))
    except OSError as e:
        raise DiveLayoutError(f"{path}: cannot be read ({e.strerror})") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise DiveLayoutError(f"{path}{f':{mark.line + 1}' if mark else ''}: not valid YAML "
                              f"({printable(getattr(e, 'problem', e), 80)})") from None
    if not isinstance(data, dict):
        raise DiveLayoutError(f"{path}: expected a mapping of sensors (origin, ins, dvl, depth, usbl, camera1, ...)")
    res = VehicleArms(path)

    def number(node: dict, keys: tuple[str, ...], where: str) -> float:
        for k in keys:
            if k in node:
                try:
                    v = float(node[k])
                except (TypeError, ValueError):
                    raise DiveLayoutError(f"{path}: {where}.{k} is {printable(repr(node[k]), 40)}, "
                                          "expected a number") from None
                if not math.isfinite(v):
                    raise DiveLayoutError(f"{path}: {where}.{k} is {v}, expected a finite number")
                return v
        return 0.0

    xyz_keys = (("surge_m", "x_offset"), ("sway_m", "y_offset"), ("heave_m", "z_offset"))
    rpy_keys = (("roll_deg",), ("pitch_deg",), ("yaw_deg",))
    origin = data.get("origin") if isinstance(data.get("origin"), dict) else {}
    o = [number(origin, k, "origin") for k in xyz_keys]
    if any(number(origin, k, "origin") for k in rpy_keys):
        res.notes.append("the origin entry has mounting angles, which are not applied (body axes = vehicle axes); "
                         "REVIEW")
    for arm, key in VEHICLE_YAML_ENTRIES.items():
        if key == "camera1" and camera in data:
            key = camera
        node = data.get(key)
        if not isinstance(node, dict):
            res.notes.append(f"no {key} entry: {arm} left at its default, REVIEW")
            continue
        xyz = [round(number(node, k, key) - o[i], 6) for i, k in enumerate(xyz_keys)]
        res.arms[arm] = xyz + [round(number(node, k, key), 6) for k in rpy_keys]
        res.sources[arm] = key
    return res


# ------------------------------------------------------------------------------------------------ image levels

_WHITE_LEVELS = (255, 1023, 4095, 16383, 65535)


@dataclass
class ImageLevels:
    """The range the dive's images really use (a 12-bit camera writes 16-bit TIFFs): what `init` measured."""

    n_images: int
    n_left: int
    n_right: int
    dtype: str
    max_seen: float
    min_seen: float
    white_level: float | None
    black_level: float
    white_note: str
    black_note: str


def read_image(path: Path) -> np.ndarray | None:
    """An image as stored (any depth), or None. Reads the bytes in Python, so that any file name works."""
    import cv2

    from core.image_source import in_bag, read_bag_image

    if in_bag(path):
        try:
            return read_bag_image(path)
        except SeafloorError:
            return None
    try:
        data = np.fromfile(path, dtype=np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except (OSError, ValueError, cv2.error):
        return None
    return img


def measure_image_levels(folder: Path, names: list[str], n: int = 32) -> ImageLevels | None:
    """White (and black) level from about `n` images spread through the dive, half from each camera.

    White level: the smallest of 255, 1023, 4095, 16383, 65535 (1.0 for float images) that holds the brightest
    value seen, never more than the container's maximum. Black level: only when every image's darkest pixel
    sits on a common non-zero floor (a sensor offset does that; scene light, backscatter and vignetting, which
    also keep the darkest pixels above 0, do not); otherwise 0, and the comment says what was seen.
    """
    from core.formats.acfr_images import image_side, is_acfr_image_name

    left = [m for m in names if is_acfr_image_name(m) and image_side(m) == "L"]
    right = [m for m in names if is_acfr_image_name(m) and image_side(m) == "R"]
    groups = [left, right] if left or right else [list(names)]
    picks: list[tuple[str, str]] = []
    for g, side in zip(groups, ("L", "R") if len(groups) == 2 else ("?",)):
        k = min(len(g), max(1, n // len(groups)))
        if k:
            picks += [(g[i], side) for i in np.unique(np.linspace(0, len(g) - 1, k).round().astype(int))]
    mins, maxs, dtypes, sides = [], [], [], []
    for name, side in picks:
        img = read_image(folder / name)
        if img is None or img.size == 0:
            continue
        mins.append(float(img.min()))
        maxs.append(float(img.max()))
        dtypes.append(img.dtype)
        sides.append(side)
    if not maxs:
        return None
    kinds = sorted({str(d) for d in dtypes})
    dtype = np.result_type(*dtypes)
    mx, mn = max(maxs), min(mins)
    what = (f"{len(maxs)} images ({sides.count('L')} left, {sides.count('R')} right) spread through the dive: "
            f"{'/'.join(kinds)} files, brightest value {mx:g}")
    if np.issubdtype(dtype, np.floating):
        white = 1.0 if mx <= 1.0 else None
        wnote = what + (" -> 1.0 (float images in [0, 1])" if white else " -> unknown scale for float images; "
                        "set white_level by hand")
    else:
        cmax = float(np.iinfo(dtype).max)
        white = float(next((c for c in _WHITE_LEVELS if c >= mx and c <= cmax), cmax))
        bits = {255: 8, 1023: 10, 4095: 12, 16383: 14, 65535: 16}.get(int(white))
        wnote = what + f" -> {white:g}" + (f" ({bits}-bit data" + (f" in a {dtype.itemsize * 8}-bit container)"
                                                                   if bits != dtype.itemsize * 8 else ")")
                                           if bits else "")
        if mx < 0.5 * white and white < cmax:
            wnote += "; the sample is dark, so the camera may have more bits than this"
    floor = np.percentile(mins, 90) - mn
    if len(mins) >= 4 and mn > 0 and floor <= max(3.0, 0.05 * mn) and (white is None or mn < 0.1 * white):
        black = float(np.median(mins))
        bnote = (f"every image's darkest pixel is at {mn:g}-{np.percentile(mins, 90):g}: a sensor offset, "
                 f"black level {black:g}")
    else:
        black = 0.0
        bnote = (f"left at 0: the darkest pixel of each image is {mn:g} to {max(mins):g}, which scene light can "
                 "explain as well as a sensor offset; set the camera's black level if you know it")
    return ImageLevels(len(maxs), sides.count("L"), sides.count("R"), "/".join(kinds), mx, mn, white, black,
                       wnote, bnote)


# -------------------------------------------------------------------------------------------------- dive.yaml

def _yaml_list(items: list[str]) -> str:
    return "[" + ", ".join(_q(i) for i in items) + "]"


def _q(s: str) -> str:
    """A YAML double-quoted scalar for any string: JSON's escapes (ASCII only) are valid YAML escapes."""
    import json

    return json.dumps(str(s), ensure_ascii=True)


def _comment(text: str, indent: str = "", width: int = 116) -> list[str]:
    """`text` as YAML comment lines, escaped and wrapped."""
    import textwrap

    return [f"{indent}# {ln}" for ln in textwrap.wrap(printable(text, 1000), width - len(indent) - 2)]


def _num(v: float) -> str:
    return repr(float(v)) if math.isfinite(float(v)) else "0.0"


def render_dive_yaml(det: Detection, name: str | None = None, dive_root: Path | None = None) -> str:
    """A commented dive.yaml for the user to review. `dive_root`: set when it is written outside the dive."""
    from core.dive_spec import LeverArms

    if det.origin is None:
        raise DiveLayoutError(f"{det.root}: cannot find the dive origin (no mission.cfg with MAG_VAR_LAT/"
                              "MAG_VAR_LNG and no GPS fix with lat/lon); pass --origin=LAT,LON (with '=', so that a "
                              "negative latitude is not taken for an option)")
    if det.nav_format is None:
        raise DiveLayoutError(f"{det.root}: found no navigation (expected dRAWLOGS*/*.RAW.auv or a native nav/ "
                              "folder with dvl.csv, depth.csv, attitude.csv)")
    lat, lon = det.origin
    name = name or det.root.name
    att = ", ".join(f"{k} ({v} lines)" for k, v in det.attitude_sources.items()) or (
        "not used: the bag's ros.attitude topic" if det.nav_format == "rosbag" else
        "not used: nav_standard.json's orientation records" if det.nav_format == "oplab" else "none found")
    lines = [
        "# dive.yaml written by `seafloor init`. REVIEW every value marked REVIEW before processing.",
        "# Schema: core/dive_spec.py; layout: docs/dive-folder.md; formats: docs/formats.md.",
        *([f"# The dive folder is {printable(dive_root, 400)}. This file lives in the products folder (`--out`),",
           "# and every path below is relative to the dive folder."] if dive_root else []),
        "# What init found:",
        *[f"#   {printable(n, 400)}" for n in det.notes],
        "version: 1",
        f"name: {_q(name)}",
        "vehicle: \"unknown\"            # REVIEW: e.g. sirius",
        f"# origin from {printable(det.origin_source)}",
        f"origin: {{latitude_deg: {_num(lat)}, longitude_deg: {_num(lon)}}}",
        "nav:",
        f"  format: {det.nav_format}",
        f"  files: {_yaml_list(det.nav_files)}",
        f"  attitude_source: auto        # PHINS_COMPASS > 3DM > RDI; found: {att}",
        "images:",
        f"  format: {det.images_format or 'acfr'}" + ("" if det.images_format else "   # REVIEW: no images found"),
        f"  folder: {_q(det.images_folder or 'images')}",
        f"  bayer: {det.bayer}".ljust(31) + "# left (colour) camera; none if already demosaiced",
        "  max_pair_dt_s: 0.01          # left/right further apart are not a pair",
    ]
    lv = det.levels
    if lv is None:
        lines += ["  # REVIEW: no image could be read to measure the levels; null = the container's maximum",
                  "  white_level: null", "  black_level: 0.0"]
    else:
        lines += [*_comment(f"REVIEW white_level: measured by init on {lv.white_note}", "  "),
                  f"  white_level: {'null' if lv.white_level is None else _num(lv.white_level)}",
                  *_comment(f"REVIEW black_level: {lv.black_note}", "  "),
                  f"  black_level: {_num(lv.black_level)}"]
    lines += [
        "calibration:",
        f"  format: {det.calibration_format or 'acfr_calib'}"
        + ("" if det.calibration_format else "   # REVIEW: no calibration found"),
        f"  file: {_q(det.calibration_file or 'calib/stereo.calib')}",
        "# Seconds added to each sensor's stamps to bring it to UTC. REVIEW if clocks were not synchronised.",
        f"time_offsets_s: {{dvl: 0.0, depth: 0.0, attitude: 0.0, usbl: 0.0, images: {_num(det.time_offset_images)}}}",
        "# body_T_sensor: [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg], body x forward, y starboard, z down;",
        "# body_R_sensor = Rz(yaw) Ry(pitch) Rx(roll).",
    ]
    defaults = vars(LeverArms())
    comments = {"body_T_dvl": "DVL velocities are rotated by its angles", "body_T_depth": "its angles are ignored",
                "body_T_attitude": "its angles are removed from the readings",
                "body_T_cam_left": "down-looking, image top to the bow: yaw 90"}
    veh = det.vehicle
    if veh is not None and veh.arms:
        if veh.kind == "bag":
            lines += [f"# REVIEW: from the static TF of {printable(veh.path, 400)} (base frame to each topic's frame, "
                      "turned from ROS", "# x fwd, y left, z up to x fwd, y starboard, z down); sensors it lacks "
                      "keep the defaults."]
        else:
            lines += [f"# REVIEW: from {printable(veh.path, 400)} (oplab surge/sway/heave m and roll/pitch/yaw deg, "
                      "the same axes, angle order and", "# rotation; positions relative to its origin entry); "
                      "entries it lacks keep the defaults."]
    else:
        lines += ["# REVIEW: measure these on the vehicle (or put an oplab vehicle.yaml beside the dive and run init "
                  "again);", "# the defaults put every sensor at the body origin."]
    lines.append("lever_arms:")
    for arm, default in defaults.items():
        v = veh.arms.get(arm) if veh else None
        src = f"{'' if veh.kind == 'bag' else 'vehicle.yaml '}{veh.sources[arm]}" if v is not None else "default"
        vals = ", ".join(_num(x) for x in (v if v is not None else default))
        lines.append(f"  {arm}: [{vals}]".ljust(58) + f"  # {src}; {comments.get(arm, '')}".rstrip("; "))
    if det.ros:
        lines += ["# REVIEW: which topic is which sensor (chosen by message type; core/dive_spec.py RosTopics).",
                  "ros:", *[f"  {k}: {_q(v)}" for k, v in det.ros.items()],
                  "  base_frame: base_link", "  water_density_kgm3: 1025.0      # REVIEW: pressure to depth",
                  "  surface_pressure_pa: 101325.0"]
    lines += [
        "# Plausibility limits for `seafloor check` (warnings only). REVIEW max_depth_m: the vehicle's rated depth.",
        "limits: {max_depth_m: 6000.0, min_depth_m: -1.0, max_vertical_speed_mps: 2.0, usbl_max_dr_distance_m: 10.0}",
        "notes: \"\"",
    ]
    return "\n".join(lines) + "\n"


def init_dive(root: str | Path, origin: tuple[float, float] | None = None, force: bool = False,
              name: str | None = None, out: str | Path | None = None,
              vehicle: str | Path | None = None) -> tuple[Path, Detection]:
    """Detect what `root` holds and write dive.yaml (refusing to overwrite unless force).

    It goes to `root/dive.yaml`, or to `out/dive.yaml` (the products folder) when `out` is given: the way to
    describe a read-only dive, whose folder is never written. A read-only dive without `out` is an error.
    """
    from pipeline.dive import read_only_reason
    from core.dive_spec import load_dive_spec
    from core.formats.load import list_image_files

    root = Path(root).resolve()
    if not root.is_dir():
        raise DiveLayoutError(f"{root}: no such folder")
    products = Path(out).resolve() if out else None
    if products is None and (why := read_only_reason(root)):
        raise DiveLayoutError(f"{root}: {why}, so dive.yaml cannot be written there; pass --out DIR (the products "
                              f"folder) to write DIR/dive.yaml, then `seafloor check {root} --out DIR` and "
                              f"`seafloor process {root} --out DIR`")
    target = (products or root) / "dive.yaml"
    if target.exists() and not force:
        raise DiveLayoutError(f"{target}: already exists; review it, or pass --force to write a new one over it")
    det = detect_dive(root, origin, out=products, vehicle=vehicle)
    if products is not None and (root / "dive.yaml").is_file():
        det.notes.append(f"the dive has its own dive.yaml; this one, in the products folder, takes precedence "
                         f"for products in {products}")
    if det.images_folder is not None:
        det.levels = measure_image_levels(root / det.images_folder,
                                          det.image_names or list_image_files(root / det.images_folder))
    text = render_dive_yaml(det, name, dive_root=root if products is not None and products != root else None)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:  # validate before it lands anywhere
        (Path(tmp) / "dive.yaml").write_text(text, encoding="utf-8")
        load_dive_spec(Path(tmp) / "dive.yaml")
    from core.atomic import atomic_write_text

    try:
        atomic_write_text(target, text)
    except OSError as e:  # e.g. a read-only mount that the mode bits did not show
        raise DiveLayoutError(f"{target}: cannot be written ({e.strerror})"
                              + ("; pass --out DIR to write dive.yaml into a products folder" if products is None
                                 else "")) from None
    return target, det


# ------------------------------------------------------------------------------------------------------- check

@dataclass
class StreamStats:
    name: str
    count: int
    rate_hz: float
    start_s: float
    end_s: float
    n_gaps: int
    largest_gap_s: float
    largest_gap_at_s: float
    extra: str = ""

    @property
    def span_s(self) -> float:
        return self.end_s - self.start_s if self.count else 0.0


def stream_stats(name: str, stamp_s: np.ndarray, extra: str = "", min_gap_s: float = 1.0) -> StreamStats:
    """Count, rate, span and gaps (a gap: more than max(5 x median interval, min_gap_s) without a reading)."""
    t = np.asarray(stamp_s, dtype=float)
    n = len(t)
    if n == 0:
        return StreamStats(name, 0, 0.0, math.nan, math.nan, 0, 0.0, math.nan, extra)
    if n == 1:
        return StreamStats(name, 1, 0.0, t[0], t[0], 0, 0.0, math.nan, extra)
    dt = np.diff(t)
    med = float(np.median(dt))
    thr = max(5 * med, min_gap_s)
    gaps = dt > thr
    k = int(np.argmax(dt))
    return StreamStats(name, n, (n - 1) / (t[-1] - t[0]) if t[-1] > t[0] else 0.0, t[0], t[-1], int(gaps.sum()),
                       float(dt[k]) if gaps.any() else 0.0, float(t[k]) if gaps.any() else math.nan, extra)


@dataclass
class Problem:
    fatal: bool
    where: str
    what: str

    def __str__(self) -> str:
        return f"{'ERROR' if self.fatal else 'warning'}: {self.where}: {self.what}"


@dataclass
class CheckResult:
    root: Path
    streams: list[StreamStats] = field(default_factory=list)
    n_pairs: int = 0
    unpaired: list[str] = field(default_factory=list)  # examples (up to 5 per reason)
    n_unpaired: int = 0
    calibration: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)  # ReadReport.to_dict()
    skipped_labels: dict[str, int] = field(default_factory=dict)  # sensors the pipeline does not use: lines
    images: dict = field(default_factory=dict)  # check_inputs.ImageScan.to_dict()
    navigation: dict = field(default_factory=dict)  # plausibility counts: kind -> {count, examples}
    spec_path: str = ""
    problems: list[Problem] = field(default_factory=list)
    sources: list[StreamStats] = field(default_factory=list)  # per bag topic or oplab file (detect_other)

    @property
    def ok(self) -> bool:
        return not any(p.fatal for p in self.problems)

    def problem(self, fatal: bool, where: str, what: str) -> None:
        self.problems.append(Problem(fatal, where, what))

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {"root": str(self.root), "ok": self.ok, "dive_yaml": self.spec_path,
                "streams": [asdict(s) | {"span_s": s.span_s} for s in self.streams], "n_pairs": self.n_pairs,
                "unpaired": list(self.unpaired), "n_unpaired": self.n_unpaired, "calibration": self.calibration,
                "skipped": self.skipped, "skipped_labels": dict(self.skipped_labels), "images": self.images,
                "navigation": self.navigation, "problems": [asdict(p) for p in self.problems],
                "sources": [asdict(s) | {"span_s": s.span_s} for s in self.sources]}

    def findings(self, f, fatal: bool = False) -> None:
        """One problem per kind of a check_inputs.Findings: the first example's place, the count, its detail and
        the next examples' places (as the readers' file:line reports are shown)."""
        for kind, n in f.counts.items():
            ex = f.examples.get(kind, [])
            where, detail = ex[0] if ex else ("", "")
            also = [w for w, _ in ex[1:3]]
            self.problem(fatal, where, f"{kind}: {n}" + (f" ({detail}" if detail else "")
                         + (f"; also {', '.join(also)}" if also else "") + (")" if detail else ""))


def calibration_summary(calib) -> dict:
    """Focal lengths, principal points, baseline, and rectification sanity of a StereoCalibration.

    `rect_vertical_error_px`: points seen by both cameras (0.5-5 m in front, a grid over the left image) are
    projected with the calibration's distortion, then undistorted and rectified: the mean |v_left - v_right|
    should be ~0 px for a consistent calibration (it is a numerical self-check, not a calibration accuracy).
    `rect_roi_fraction`: the part of each image inside stereoRectify's valid ROI at alpha=0.
    The real error on images is `feature_rectification_error`.
    """
    import cv2

    from core.formats.acfr_calib import rectify

    w, h = calib.image_size
    R1, R2, P1, P2, Q = rectify(calib)
    _, _, _, _, _, roi1, roi2 = cv2.stereoRectify(calib.K_left, calib.dist_left, calib.K_right, calib.dist_right,
                                                  (w, h), calib.right_R_left, calib.right_t_left_m.reshape(3, 1),
                                                  alpha=0, flags=cv2.CALIB_ZERO_DISPARITY)
    uu, vv = np.meshgrid(np.linspace(0.1 * w, 0.9 * w, 9), np.linspace(0.1 * h, 0.9 * h, 7))
    pts = cv2.undistortPoints(np.stack([uu.ravel(), vv.ravel()], 1).reshape(-1, 1, 2), calib.K_left,
                              calib.dist_left).reshape(-1, 2)
    errs = []
    for depth in (0.5, 1.0, 2.0, 5.0):
        X = np.column_stack([pts * depth, np.full(len(pts), depth)])
        Xr = X @ calib.right_R_left.T + calib.right_t_left_m
        front = Xr[:, 2] > 0
        ul, _ = cv2.projectPoints(X[front], np.zeros(3), np.zeros(3), calib.K_left, calib.dist_left)
        ur, _ = cv2.projectPoints(X[front], cv2.Rodrigues(calib.right_R_left)[0], calib.right_t_left_m,
                                  calib.K_right, calib.dist_right)
        rl = cv2.undistortPoints(ul, calib.K_left, calib.dist_left, R=R1, P=P1).reshape(-1, 2)
        rr = cv2.undistortPoints(ur, calib.K_right, calib.dist_right, R=R2, P=P2).reshape(-1, 2)
        inside = (ur.reshape(-1, 2)[:, 0] >= 0) & (ur.reshape(-1, 2)[:, 0] < w) & \
                 (ur.reshape(-1, 2)[:, 1] >= 0) & (ur.reshape(-1, 2)[:, 1] < h)
        errs.append(np.abs(rl[inside, 1] - rr[inside, 1]))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {
        "image_size": [w, h],
        "fx_left": float(calib.K_left[0, 0]), "fy_left": float(calib.K_left[1, 1]),
        "cx_left": float(calib.K_left[0, 2]), "cy_left": float(calib.K_left[1, 2]),
        "fx_right": float(calib.K_right[0, 0]), "fy_right": float(calib.K_right[1, 1]),
        "cx_right": float(calib.K_right[0, 2]), "cy_right": float(calib.K_right[1, 2]),
        "baseline_m": calib.baseline_m,
        "rotation_deg": float(np.degrees(np.arccos(np.clip((np.trace(calib.right_R_left) - 1) / 2, -1, 1)))),
        "rectified_f_px": float(P1[0, 0]),
        "rect_vertical_error_px": float(e.mean()) if len(e) else math.nan,
        "rect_vertical_error_max_px": float(e.max()) if len(e) else math.nan,
        "rect_roi_fraction": [float(r[2] * r[3]) / (w * h) for r in (roi1, roi2)],
    }


def feature_rectification_error(calib, pairs: list[tuple[np.ndarray, np.ndarray]], max_features: int = 3000,
                                max_dy_px: float = 20.0) -> dict:
    """Vertical disparity of SIFT matches between rectified left and right images: the calibration's real error.

    Args:
        calib: the stereo calibration.
        pairs: (left, right) images as float grey (H, W) in any range, at the calibration's image size.
        max_features: SIFT features per image.
        max_dy_px: matches with a larger |dy| are outliers (wrong matches), not calibration error.
    Returns:
        {"n_pairs", "n_matches", "dy_median_px", "dy_mean_px", "dy_p90_px", "dy_signed_median_px"}; NaN figures when
        no match survives (e.g. textureless images).
    """
    import cv2

    from core.formats.acfr_calib import rectify

    w, h = calib.image_size
    R1, R2, P1, P2, _ = rectify(calib)
    maps = [cv2.initUndistortRectifyMap(K, D, R, P, (w, h), cv2.CV_32FC1)
            for K, D, R, P in ((calib.K_left, calib.dist_left, R1, P1), (calib.K_right, calib.dist_right, R2, P2))]
    sift = cv2.SIFT_create(nfeatures=max_features)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    dys: list[np.ndarray] = []
    for left, right in pairs:
        rect = []
        for img, (mx, my) in zip((left, right), maps):
            r = cv2.remap(np.asarray(img, dtype=np.float32), mx, my, cv2.INTER_LINEAR)
            lo, hi = np.percentile(r, [1, 99])
            rect.append(np.clip((r - lo) / max(hi - lo, 1e-12) * 255, 0, 255).astype(np.uint8))
        (kl, dl), (kr, dr) = (sift.detectAndCompute(r, None) for r in rect)
        if dl is None or dr is None or len(kl) < 2 or len(kr) < 2:
            continue
        good = [m for m, n in (x for x in matcher.knnMatch(dl, dr, k=2) if len(x) == 2)
                if m.distance < 0.75 * n.distance]
        if not good:
            continue
        pl = np.array([kl[m.queryIdx].pt for m in good])
        pr = np.array([kr[m.trainIdx].pt for m in good])
        dy = pl[:, 1] - pr[:, 1]
        keep = (np.abs(dy) < max_dy_px) & (pl[:, 0] - pr[:, 0] > -1.0)  # disparity >= 0 after rectification
        dys.append(dy[keep])
    d = np.concatenate(dys) if dys else np.zeros(0)
    nan = math.nan
    return {"n_pairs": len(pairs), "n_matches": int(len(d)),
            "dy_median_px": float(np.median(np.abs(d))) if len(d) else nan,
            "dy_mean_px": float(np.mean(np.abs(d))) if len(d) else nan,
            "dy_p90_px": float(np.percentile(np.abs(d), 90)) if len(d) else nan,
            "dy_signed_median_px": float(np.median(d)) if len(d) else nan}


def _load_pairs_for_check(folder: Path, images, bayer: str, n: int,
                          levels=None) -> list[tuple[np.ndarray, np.ndarray]]:
    from core.image_source import image_exists
    from stereo.preprocess import load_raw_image, to_grey

    if n <= 0 or images is None or len(images) == 0:
        return []
    idx = np.unique(np.linspace(0, len(images) - 1, min(n, len(images))).round().astype(int))
    out = []
    b = None if bayer.lower() == "none" else bayer.lower()
    for i in idx:
        lp, rp = folder / images.left[i], folder / images.right[i]
        if image_exists(lp) and image_exists(rp):
            out.append((to_grey(load_raw_image(lp, b, levels=levels)), to_grey(load_raw_image(rp, None, levels=levels))))
    return out


_LABEL_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _split_where(msg: str, root: Path) -> tuple[str, str]:
    """A reader's "path[:line]: what" message as (place relative to the dive, what)."""
    m = re.match(r"^(/[^:]*(?::\d+)?): (.*)$", msg, re.S)
    if not m:
        return "", msg
    where = m.group(1)
    try:
        where = Path(where.split(":")[0]).relative_to(root).as_posix() + (
            where[len(where.split(":")[0]):])
    except ValueError:
        pass
    return where, m.group(2)


def check_dive(root: str | Path, n_image_pairs: int = 3, out: str | Path | None = None,
               nav_cfg=None) -> CheckResult:
    """Validate a dive folder: dive.yaml, every navigation stream, image pairs, calibration. Reads only.

    `out`: the products folder, whose dive.yaml (written by `seafloor init DIVE --out DIR`) wins over the dive's.
    """
    from core.dive_spec import load_dive_spec, locate_dive_spec
    from core.formats.load import list_image_files, load_nav

    root = Path(root).resolve()
    res = CheckResult(root)
    try:
        spec_path = locate_dive_spec(root, Path(out).resolve() if out else None)
        res.spec_path = str(spec_path)
        spec = load_dive_spec(spec_path)
    except SeafloorError as e:
        msg = str(e)
        where, _, what = msg.partition(": ") if msg.startswith("/") else ("dive.yaml", "", msg)
        res.problem(True, where, what)
        return res
    if spec.nav.format in ("rosbag", "oplab"):
        from pipeline.detect_other import source_stats

        try:
            res.sources = source_stats(root, spec)
        except SeafloorError as e:
            res.problem(True, "navigation", str(e))
    try:
        nav = load_nav(root, spec)
    except SeafloorError as e:
        res.problem(True, "navigation", str(e))
        nav = None
    scan = None
    if nav is not None:
        d = nav.dvl
        nvalid = int(d.valid.sum())
        alt = d.altitude_m[np.isfinite(d.altitude_m)]
        res.streams.append(stream_stats("DVL", d.stamp_s, f"{nvalid} valid ({100 * nvalid / max(1, len(d.valid)):.0f}%)"
                                        + (f", altitude {alt.min():.1f}-{alt.max():.1f} m" if len(alt) else "")))
        dep = nav.depth.depth_m
        res.streams.append(stream_stats("depth", nav.depth.stamp_s,
                                        f"{dep.min():.1f}-{dep.max():.1f} m" if len(dep) else ""))
        res.streams.append(stream_stats("attitude", nav.attitude.stamp_s, f"source {nav.attitude.source}"))
        required = list(res.streams)
        if 0 < nvalid < len(d.valid):  # stretches without bottom lock, which dead reckoning has to bridge
            lock = stream_stats("DVL lock", d.stamp_s[d.valid], "valid pings only")
            res.streams.append(lock)
            if lock.n_gaps:
                res.problem(False, "navigation", f"DVL bottom lock lost {lock.n_gaps} time(s), longest "
                                                 f"{lock.largest_gap_s:.1f} s after {_fmt_t(lock.largest_gap_at_s)} UTC")
        if nav.usbl is not None:
            res.streams.append(stream_stats("USBL", nav.usbl.stamp_s, min_gap_s=30.0))
        if nav.gps is not None:
            res.streams.append(stream_stats("GPS", nav.gps.stamp_s, min_gap_s=30.0))
        for s in required:
            if s.count == 0:
                res.problem(True, "navigation", f"no {s.name} readings")
            elif s.n_gaps:
                res.problem(False, "navigation", f"{s.name}: {s.n_gaps} gap(s), largest {s.largest_gap_s:.1f} s "
                                                 f"after {_fmt_t(s.largest_gap_at_s)} UTC")
        if len(d.valid) and nvalid == 0:
            res.problem(True, "navigation", "no valid DVL bottom-track ping")
        res.skipped = nav.report.to_dict()
        for reason, n in sorted(nav.report.counts.items()):
            ex = nav.report.examples.get(reason, [])
            if reason.startswith("unpaired image"):
                continue
            label = reason.removeprefix("unknown label ")
            if label != reason and _LABEL_NAME.match(label):
                res.skipped_labels[label] = n  # a sensor seafloor does not use (OAS, YSI, ...): not a problem
                continue
            res.problem(False, ex[0] if ex else "navigation", f"{reason}: {n}"
                        + (f" (also {', '.join(ex[1:3])})" if len(ex) > 1 else ""))
        _check_nav_plausibility(res, root, spec, nav, nav_cfg)
        if nav.images is not None:
            res.n_pairs = len(nav.images)
            res.streams.append(stream_stats("image pairs", nav.images.stamp_s, min_gap_s=5.0))
            res.unpaired = [w.rsplit("/", 1)[-1] for w in nav.report.examples.get("unpaired image (VIS)", [])
                            + nav.report.examples.get("unpaired image", [])]
            n_unp = nav.report.counts.get("unpaired image (VIS)", 0) + nav.report.counts.get("unpaired image", 0)
            res.n_unpaired = n_unp
            if n_unp:
                res.problem(False, "images", f"{n_unp} unpaired image(s), e.g. {', '.join(res.unpaired[:3])}")
            folder = root / spec.images.folder
            names = [*nav.images.left, *nav.images.right]
            from core.image_source import image_exists

            missing = [n for n in names if not image_exists(folder / n)]
            if missing and not folder.is_dir():
                # A navigation-only dive (e.g. `seafloor simulate --no-images`, or images not yet copied off):
                # navigation can be processed, so this is not fatal for check.
                res.problem(False, str(folder), f"image folder not found: {len(missing)} of {len(names)} paired images "
                                                f"are not on disk (navigation only: the stereo and meshing stages "
                                                f"cannot run)")
            else:
                if missing:
                    res.problem(len(missing) == len(names), str(folder), f"{len(missing)} of {len(names)} paired "
                                                                         f"images are not on disk, e.g. {missing[0]}")
                if len(missing) < len(names):
                    scan = _scan_images(folder, nav.images)
            vis = _vis_names(root, spec) if spec.nav.format == "acfr_raw" else set()
            if vis and spec.images.format == "acfr":
                from core.formats.acfr_images import is_acfr_image_name, parse_acfr_image_name

                dt = [t - parse_acfr_image_name(n)[0] for t, n in zip(nav.images.stamp_s, nav.images.left)
                      if is_acfr_image_name(n)]
                if dt and abs(float(np.median(dt))) > 1.0:
                    res.problem(False, "images", f"the pairs' times differ from the times in their names by "
                                                 f"{float(np.median(dt)):+.1f} s (median); check the VIS clock "
                                                 "and time_offsets_s.images")
            if vis:
                extra = sorted(set(list_image_files(folder)) - vis)
                if extra:
                    res.problem(False, str(folder), f"{len(extra)} image file(s) on disk are not in the log's VIS "
                                                    f"lines, e.g. {extra[0]}")
        if res.n_pairs == 0:
            res.problem(True, "images", f"no stereo image pairs (folder {spec.images.folder})")
        _check_time_overlap(res, nav)
    calib = _check_calibration(res, root, spec, scan)
    if scan is not None:
        _finish_image_scan(res, root, spec, nav, scan, calib)
    if calib is not None and scan is not None and scan[1].usable_pairs and n_image_pairs > 0:
        usable = [i for i in range(len(nav.images)) if i not in set(scan[1].bad_pairs)]
        from core.measurements import ImagePairs

        good = ImagePairs(nav.images.stamp_s[usable], [nav.images.left[i] for i in usable],
                          [nav.images.right[i] for i in usable])
        from stereo.preprocess import Levels

        try:
            pairs = _load_pairs_for_check(root / spec.images.folder, good, spec.images.bayer, n_image_pairs,
                                          Levels(float(spec.images.black_level), spec.images.white_level))
        except SeafloorError as e:  # an unreadable image is the images' problem, not the calibration's
            res.problem(False, "images", str(e))
            pairs = []
        if pairs:
            fe = feature_rectification_error(calib, pairs)
            res.calibration["features"] = fe
            if fe["n_matches"] >= 20 and fe["dy_median_px"] > 1.0:
                res.problem(False, spec.calibration.file,
                            f"rectified SIFT matches have a median vertical disparity of {fe['dy_median_px']:.2f} px "
                            f"over {fe['n_pairs']} pairs (expected < 1 px): the calibration does not fit the images")
    return res


def _scan_images(folder: Path, images):
    """Every paired image's header, read once (check_inputs.scan_image_headers), and a first classification by
    the images' own most common sizes (refined against the calibration in _finish_image_scan)."""
    from pipeline.check_inputs import classify_images, scan_image_headers

    headers = scan_image_headers(folder, list(images.left), list(images.right))
    return headers, classify_images(headers, list(images.left), list(images.right), folder.name, None, None, "")


def _finish_image_scan(res: CheckResult, root: Path, spec, nav, scan, calib) -> None:
    from pipeline.check_inputs import classify_images, majority

    headers, first = scan
    left, right = list(nav.images.left), list(nav.images.right)
    size_r = majority(headers, right, lambda h: (h.width, h.height))
    size_l, from_ = first.size, "the other images are"
    if calib is not None and first.size == tuple(calib.image_size):  # a mismatch is the calibration's error
        size_l, from_ = tuple(calib.image_size), "the calibration is for"
        size_r = tuple(calib.image_size_right or calib.image_size)
    folder_rel = Path(spec.images.folder).as_posix()
    sc = classify_images(headers, left, right, folder_rel, size_l, size_r, from_)
    res.images = sc.to_dict()
    res.findings(sc.findings)
    if sc.n_pairs and sc.usable_pairs == 0:
        res.problem(True, folder_rel, f"no usable image pair: every one of the {sc.n_pairs} pairs has a missing or "
                                      "bad image (see the warnings above)")
    first_ok = next((n for n in left if not isinstance(headers.get(n), Exception) and headers.get(n)), None)
    if first_ok:
        h = headers[first_ok]
        res.calibration["first_image"] = {"name": first_ok, "size": [h.width, h.height], "dtype": h.dtype}


def _check_calibration(res: CheckResult, root: Path, spec, scan):
    """Load the calibration and check its numbers and its image size against the images; every error names the
    file and, where there is one, the line. Returns the calibration, or None when it is unusable."""
    from pipeline.check_inputs import acfr_calib_numbers, calibration_object_numbers, calibration_size_where
    from core.formats.load import load_calibration

    rel = spec.calibration.file
    path = root / rel
    fmt = spec.calibration.format
    bad = acfr_calib_numbers(path, rel) if fmt == "acfr_calib" else []
    if not bad:
        try:
            calib = load_calibration(root, spec)
        except SeafloorError as e:
            where, what = _split_where(str(e), root)
            res.problem(True, where or rel, what)
            return None
        except (ValueError, np.linalg.LinAlgError) as e:  # numbers a reader let through
            res.problem(True, rel, f"cannot be used: {e}")
            return None
        bad = calibration_object_numbers(calib, path, rel, fmt)
    for where, what in bad:
        res.problem(True, where, what)
    if bad:
        return None
    if scan is not None and scan[1].size is not None and tuple(scan[1].size) != tuple(calib.image_size):
        w, h = scan[1].size
        n_same = sum(1 for x in scan[0].values() if not isinstance(x, Exception) and x is not None
                     and (x.width, x.height) == (w, h))
        res.problem(True, calibration_size_where(path, rel, fmt),
                    f"the calibration is for {calib.image_size[0]}x{calib.image_size[1]} px images but the images are "
                    f"{w}x{h} px ({n_same} of {scan[1].n_checked})")
    try:
        res.calibration = calibration_summary(calib) | res.calibration
    except Exception as e:  # noqa: BLE001 - OpenCV on odd but valid numbers; the check goes on
        res.problem(True, rel, f"cannot be rectified: {type(e).__name__}: {e}")
        return None
    res.calibration["file"] = rel
    c = res.calibration
    if c["rect_vertical_error_px"] > 0.5:
        res.problem(False, rel, f"rectification vertical error {c['rect_vertical_error_px']:.2f} px (expected < 0.5)")
    if min(c["rect_roi_fraction"]) < 0.3:
        res.problem(False, rel, f"rectified valid area only {min(c['rect_roi_fraction']):.0%} of the image; check "
                                "the extrinsics")
    return calib


def _check_nav_plausibility(res: CheckResult, root: Path, spec, nav, nav_cfg=None) -> None:
    """Depths, depth steps, headings and USBL fixes the vehicle cannot have produced: counted warnings.

    nav_cfg: the navigation settings of the run (NavConfig); by default the dive's own (DIVE/config.yaml)."""
    from core.frames import lever_arm_pose
    from pipeline.check_inputs import Findings, LogIndex, depth_findings, heading_findings, index_logs, usbl_findings
    from core.formats.load import raw_nav_files

    idx = LogIndex()
    if spec.nav.format == "acfr_raw":
        try:
            idx = index_logs(raw_nav_files(root, spec))
        except SeafloorError:
            pass
    off = spec.time_offsets_s
    allf = Findings()
    parts = [depth_findings(nav.depth.stamp_s, nav.depth.depth_m, lambda t: idx.at("PAROSCI", t - off.depth),
                            spec.limits),
             heading_findings(idx.headings)]
    body_T = {k.removeprefix("body_T_"): lever_arm_pose(v[:3], v[3:]) for k, v in vars(spec.lever_arms).items()}
    if nav_cfg is None:
        try:  # the dive's own noise figures (DIVE/config.yaml), as the navigation will use them
            from pipeline.config import load_config

            nav_cfg = load_config("default", root).nav
        except SeafloorError:
            nav_cfg = None
    uf, note = usbl_findings(nav, body_T, spec.limits, lambda t: idx.at("SSBL_FIX", t - off.usbl), nav_cfg)
    parts.append(uf)
    if note:
        res.problem(False, "navigation", note)
    for f in parts:
        for k, n in f.counts.items():
            allf.counts[k] = n
            allf.examples[k] = f.examples[k]
    res.navigation = allf.to_dict()
    res.findings(allf)


def _check_time_overlap(res: CheckResult, nav) -> None:
    """Streams that do not overlap in time point at a clock offset (e.g. a log in local time, not UTC)."""
    spans = {name: (t[0], t[-1]) for name, t in (("DVL", nav.dvl.stamp_s), ("depth", nav.depth.stamp_s),
                                                  ("attitude", nav.attitude.stamp_s)) if len(t)}
    if not spans:
        return
    t0 = max(a for a, _ in spans.values())
    t1 = min(b for _, b in spans.values())
    for name, (a, b) in spans.items():
        others = [v for k, v in spans.items() if k != name]
        if others and (b < max(o[0] for o in others) or a > min(o[1] for o in others)):
            off = np.median([x for o in others for x in o]) - (a + b) / 2
            res.problem(True, "navigation", f"{name} readings ({_fmt_t(a)} to {_fmt_t(b)}) do not overlap the "
                                            f"other sensors in time; a clock offset of about {off / 3600:+.2f} h? "
                                            "(dive.yaml time_offsets_s)")
    if nav.images is None or len(nav.images) == 0 or t1 <= t0:
        return
    ti = nav.images.stamp_s
    outside = int(np.sum((ti < t0) | (ti > t1)))
    if outside == len(ti):
        off = (t0 + t1) / 2 - np.median(ti)
        res.problem(True, "images", f"no image pair lies within the navigation's time span ({_fmt_t(t0)} to "
                                    f"{_fmt_t(t1)}); a clock offset of about {off / 3600:+.2f} h? "
                                    "(dive.yaml time_offsets_s.images)")
    elif outside:
        res.problem(False, "images", f"{outside} of {len(ti)} image pairs lie outside the navigation's time span "
                                     f"({_fmt_t(t0)} to {_fmt_t(t1)}); they cannot be positioned")


def _vis_names(root: Path, spec) -> set[str]:
    """Every image file name on the VIS lines of the dive's logs (bare names)."""
    from core.formats.load import raw_nav_files

    names: set[str] = set()
    try:
        paths = raw_nav_files(root, spec)
    except SeafloorError:
        return names
    for p in paths:
        if not p.is_file():
            continue
        with open(p, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lstrip("\ufeff").startswith("VIS"):
                    toks = line.replace("\t", " ").split()
                    name = next((t for t in toks[2:] if not t.startswith("[") and ":" not in t), None)
                    if name:
                        names.add(name.replace("\\", "/").rsplit("/", 1)[-1])
    return names


def _fmt_t(t: float) -> str:
    import datetime as dt

    if not np.isfinite(t):
        return "-"
    return dt.datetime.fromtimestamp(t, tz=dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def format_check(res: CheckResult) -> str:
    """The human summary that `seafloor check` prints."""
    out = [f"dive {res.root}"]
    if res.spec_path and Path(res.spec_path) != res.root / "dive.yaml":
        out.append(f"  dive.yaml: {res.spec_path}")
    if res.streams:
        out.append(f"  {'sensor':<12} {'count':>7} {'rate Hz':>8} {'span s':>9}  {'start (UTC)':<23} {'gaps':>4}"
                   f" {'largest':>8}  notes")
        for s in res.streams:
            out.append(f"  {s.name:<12} {s.count:>7} {s.rate_hz:>8.2f} {s.span_s:>9.1f}  {_fmt_t(s.start_s):<23} "
                       f"{s.n_gaps:>4} {s.largest_gap_s:>7.1f}s  {s.extra}")
    if res.sources:
        w = max(12, *(len(s.name) for s in res.sources))
        out.append(f"  {'topic' if res.sources[0].name.startswith('/') else 'file':<{w}} {'count':>7} {'rate Hz':>8} "
                   f"{'span s':>9}  {'start (UTC)':<23} {'gaps':>4} {'largest':>8}  type; used as")
        for s in res.sources:
            out.append(f"  {printable(s.name, 80):<{w}} {s.count:>7} {s.rate_hz:>8.2f} {s.span_s:>9.1f}  "
                       f"{_fmt_t(s.start_s):<23} {s.n_gaps:>4} {s.largest_gap_s:>7.1f}s  {s.extra}")
    if res.skipped_labels:
        out.append("  skipped labels (sensors seafloor does not use): "
                   + ", ".join(f"{printable(k, 30)} {v}" for k, v in sorted(res.skipped_labels.items())))
    if res.navigation is not None and res.streams:
        nv = res.navigation
        out.append("  navigation plausibility: " + ("; ".join(f"{k} {v['count']}" for k, v in nv.items())
                                                    if nv else "no impossible depth, depth jump, heading or USBL fix"))
    out.append(f"  image pairs: {res.n_pairs}; unpaired images: {res.n_unpaired}"
               + (f" (e.g. {', '.join(res.unpaired[:3])})" if res.unpaired else ""))
    im = res.images
    if im:
        size = f"{im['size'][0]}x{im['size'][1]} px, " if im.get("size") else ""
        types = ", ".join(f"{k} {v}" for k, v in im.get("types", {}).items())
        bad = "; ".join(f"{k} {v['count']}" for k, v in im.get("problems", {}).items())
        out.append(f"  image headers: {im['checked']} checked, {size}{types}; usable pairs {im['usable_pairs']} of "
                   f"{im['pairs']}" + (f" ({bad})" if bad else ""))
    c = res.calibration
    if c.get("image_size"):
        out.append(f"  calibration {c.get('file')}: {c['image_size'][0]}x{c['image_size'][1]} px, "
                   f"left fx {c['fx_left']:.1f} fy {c['fy_left']:.1f}, right fx {c['fx_right']:.1f} "
                   f"fy {c['fy_right']:.1f}, baseline {1000 * c['baseline_m']:.1f} mm, "
                   f"rotation {c['rotation_deg']:.2f} deg")
        out.append(f"    rectification: vertical error {c['rect_vertical_error_px']:.3f} px mean "
                   f"({c['rect_vertical_error_max_px']:.3f} max), valid area "
                   f"{c['rect_roi_fraction'][0]:.0%} / {c['rect_roi_fraction'][1]:.0%}")
        fe = c.get("features")
        if fe:
            out.append(f"    rectified SIFT matches: {fe['n_matches']} over {fe['n_pairs']} pairs"
                       + (f", vertical disparity median {fe['dy_median_px']:.2f} px, 90% {fe['dy_p90_px']:.2f} px, "
                          f"signed median {fe['dy_signed_median_px']:+.2f} px" if fe["n_matches"] else
                          " (no texture to measure the calibration on)"))
    if res.problems:
        out.append(f"  problems ({sum(p.fatal for p in res.problems)} fatal):")
        out += [f"    {p}" for p in res.problems]
    out.append("OK" if res.ok else "NOT OK: fix the errors above")
    return "\n".join(out)
