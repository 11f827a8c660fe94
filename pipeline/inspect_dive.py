"""What a folder of raw dive data holds (`seafloor init`) and whether a dive is usable (`seafloor check`).

Both only read the dive folder; `init` writes the one new file dive.yaml (never over an existing one without
force), `check` writes nothing.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import DiveLayoutError, SeafloorError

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
    notes: list[str] = field(default_factory=list)


def _walk(root: Path, max_depth: int = 3):
    """Files and folders under root, breadth-first, skipping products/ truth/ and hidden folders."""
    stack = [(root, 0)]
    while stack:
        d, depth = stack.pop(0)
        try:
            entries = sorted(d.iterdir())
        except OSError:
            continue
        for p in entries:
            if p.is_dir():
                if p.name in _SKIP_DIRS or p.name.startswith(".") or depth + 1 > max_depth:
                    continue
                yield p
                stack.append((p, depth + 1))
            else:
                yield p


def _rel(p: Path, root: Path) -> str:
    return p.relative_to(root).as_posix()


def _scan_labels(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            head = line.split(None, 1)[0] if line.strip() else ""
            if head.endswith(":") or ":" in head:
                lab = head.split(":", 1)[0]
                counts[lab] = counts.get(lab, 0) + 1
    return counts


def read_mission_cfg(path: Path) -> tuple[float, float] | None:
    """(lat, lon) from an ACFR mission.cfg's MAG_VAR_LAT / MAG_VAR_LNG, or None."""
    vals: dict[str, float] = {}
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        toks = line.replace("=", " ").split()
        if len(toks) >= 2 and toks[0].upper() in ("MAG_VAR_LAT", "MAG_VAR_LNG"):
            try:
                vals[toks[0].upper()] = float(toks[1].strip('"'))
            except ValueError:
                pass
    if "MAG_VAR_LAT" in vals and "MAG_VAR_LNG" in vals:
        return vals["MAG_VAR_LAT"], vals["MAG_VAR_LNG"]
    return None


def _first_gps_latlon(paths: list[Path]) -> tuple[float, float] | None:
    for p in paths:
        with open(p, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("GPS_FIX"):
                    kv = dict(re.findall(r"(lat|lon):\s*(-?[\d.]+)", line))
                    if "lat" in kv and "lon" in kv:
                        return float(kv["lat"]), float(kv["lon"])
    return None


def _looks_like_stereo_yaml(path: Path) -> bool:
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:20000]
    except OSError:
        return False
    return ("camera_matrix" in head and "extrinsics" in head) or ("M1" in head and "D1" in head)


def _native_image_folder(images_csv: Path, dirs: list[Path]) -> Path:
    """The folder holding the first left image that images.csv names (else the csv's own folder)."""
    import csv

    with open(images_csv, encoding="utf-8", errors="replace") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if len(rows) >= 2 and "left" in rows[0]:
        name = rows[1][rows[0].index("left")].strip()
        for d in dirs:
            if (d / name).is_file():
                return d
    return images_csv.parent


def detect_dive(root: str | Path, origin: tuple[float, float] | None = None) -> Detection:
    """Look through a raw dive folder: navigation logs, image folder, calibration, origin."""
    from pipeline.formats.acfr_images import is_acfr_image_name
    from pipeline.formats.load import list_image_files

    root = Path(root).resolve()
    if not root.is_dir():
        raise DiveLayoutError(f"{root}: no such folder")
    det = Detection(root)
    files = list(_walk(root))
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
        det.notes.append(f"nav: {len(raws)} ACFR log(s); lines: "
                         + ", ".join(f"{k} {v}" for k, v in sorted(det.labels.items())))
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
        ymls = [p for p in files if p.is_file() and p.suffix.lower() in (".yaml", ".yml", ".xml")
                and p.name not in ("dive.yaml", "config.yaml", "mission.yaml", "vehicle.yaml")
                and _looks_like_stereo_yaml(p)]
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
    return det


def _yaml_list(items: list[str]) -> str:
    return "[" + ", ".join(_q(i) for i in items) + "]"


def _q(s: str) -> str:
    import json

    return json.dumps(s)


def render_dive_yaml(det: Detection, name: str | None = None) -> str:
    """A commented dive.yaml for the user to review."""
    if det.origin is None:
        raise DiveLayoutError(f"{det.root}: cannot find the dive origin (no mission.cfg with MAG_VAR_LAT/"
                              "MAG_VAR_LNG and no GPS fix with lat/lon); pass --origin=LAT,LON (with '=', so that a "
                              "negative latitude is not taken for an option)")
    if det.nav_format is None:
        raise DiveLayoutError(f"{det.root}: found no navigation (expected dRAWLOGS*/*.RAW.auv or a native nav/ "
                              "folder with dvl.csv, depth.csv, attitude.csv)")
    lat, lon = det.origin
    name = name or det.root.name
    att = ", ".join(f"{k} ({v} lines)" for k, v in det.attitude_sources.items()) or "none found"
    lines = [
        "# dive.yaml written by `seafloor init`. REVIEW every value marked REVIEW before processing.",
        "# Schema: pipeline/dive_spec.py; layout: docs/dive-folder.md; formats: docs/formats.md.",
        "# What init found:",
        *[f"#   {n}" for n in det.notes],
        "version: 1",
        f"name: {_q(name)}",
        "vehicle: \"unknown\"            # REVIEW: e.g. sirius",
        f"# origin from {det.origin_source}",
        f"origin: {{latitude_deg: {lat!r}, longitude_deg: {lon!r}}}",
        "nav:",
        f"  format: {det.nav_format}",
        f"  files: {_yaml_list(det.nav_files)}",
        f"  attitude_source: auto        # PHINS_COMPASS > 3DM > RDI; found: {att}",
        "images:",
        f"  format: {det.images_format or 'acfr'}" + ("" if det.images_format else "   # REVIEW: no images found"),
        f"  folder: {_q(det.images_folder or 'images')}",
        "  bayer: RGGB                  # left (colour) camera; none if already demosaiced",
        "  max_pair_dt_s: 0.01          # left/right further apart are not a pair",
        "calibration:",
        f"  format: {det.calibration_format or 'acfr_calib'}"
        + ("" if det.calibration_format else "   # REVIEW: no calibration found"),
        f"  file: {_q(det.calibration_file or 'calib/stereo.calib')}",
        "# Seconds added to each sensor's stamps to bring it to UTC. REVIEW if clocks were not synchronised.",
        "time_offsets_s: {dvl: 0.0, depth: 0.0, attitude: 0.0, usbl: 0.0, images: 0.0}",
        "# body_T_sensor: [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg], body x forward, y starboard, z down.",
        "# REVIEW: measure these on the vehicle; the defaults put every sensor at the body origin.",
        "lever_arms:",
        "  body_T_dvl: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]       # DVL velocities are rotated by its angles",
        "  body_T_depth: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "  body_T_attitude: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "  body_T_usbl: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "  body_T_cam_left: [0.0, 0.0, 0.0, 0.0, 0.0, 90.0]  # down-looking, image top to the bow",
        "notes: \"\"",
    ]
    return "\n".join(lines) + "\n"


def init_dive(root: str | Path, origin: tuple[float, float] | None = None, force: bool = False,
              name: str | None = None) -> tuple[Path, Detection]:
    """Detect what `root` holds and write `root/dive.yaml` (refusing to overwrite unless force)."""
    from pipeline.atomic import atomic_write_text
    from pipeline.dive_spec import load_dive_spec

    root = Path(root).resolve()
    out = root / "dive.yaml"
    if out.exists() and not force:
        raise DiveLayoutError(f"{out}: already exists; review it, or pass --force to write a new one over it")
    det = detect_dive(root, origin)
    text = render_dive_yaml(det, name)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:  # validate before it lands in the dive folder
        (Path(tmp) / "dive.yaml").write_text(text, encoding="utf-8")
        load_dive_spec(Path(tmp) / "dive.yaml")
    atomic_write_text(out, text)
    return out, det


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
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(p.fatal for p in self.problems)

    def problem(self, fatal: bool, where: str, what: str) -> None:
        self.problems.append(Problem(fatal, where, what))

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {"root": str(self.root), "ok": self.ok,
                "streams": [asdict(s) | {"span_s": s.span_s} for s in self.streams], "n_pairs": self.n_pairs,
                "unpaired": list(self.unpaired), "n_unpaired": self.n_unpaired, "calibration": self.calibration, "skipped": self.skipped,
                "problems": [asdict(p) for p in self.problems]}


def calibration_summary(calib) -> dict:
    """Focal lengths, principal points, baseline, and rectification sanity of a StereoCalibration.

    `rect_vertical_error_px`: points seen by both cameras (0.5-5 m in front, a grid over the left image) are
    projected with the calibration's distortion, then undistorted and rectified: the mean |v_left - v_right|
    should be ~0 px for a consistent calibration (it is a numerical self-check, not a calibration accuracy).
    `rect_roi_fraction`: the part of each image inside stereoRectify's valid ROI at alpha=0.
    The real error on images is `feature_rectification_error`.
    """
    import cv2

    from pipeline.formats.acfr_calib import rectify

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

    from pipeline.formats.acfr_calib import rectify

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


def _load_pairs_for_check(folder: Path, images, bayer: str, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    from stereo.preprocess import load_raw_image, to_grey

    if n <= 0 or images is None or len(images) == 0:
        return []
    idx = np.unique(np.linspace(0, len(images) - 1, min(n, len(images))).round().astype(int))
    out = []
    b = None if bayer.lower() == "none" else bayer.lower()
    for i in idx:
        lp, rp = folder / images.left[i], folder / images.right[i]
        if lp.exists() and rp.exists():
            out.append((to_grey(load_raw_image(lp, b)), to_grey(load_raw_image(rp, None))))
    return out


def check_dive(root: str | Path, n_image_pairs: int = 3) -> CheckResult:
    """Validate a dive folder: dive.yaml, every navigation stream, image pairs, calibration. Reads only."""
    from pipeline.dive_spec import load_dive_spec
    from pipeline.formats.load import list_image_files, load_calibration, load_nav

    root = Path(root).resolve()
    res = CheckResult(root)
    try:
        spec = load_dive_spec(root / "dive.yaml")
    except SeafloorError as e:
        msg = str(e)
        where, _, what = msg.partition(": ") if msg.startswith(str(root)) else ("dive.yaml", "", msg)
        res.problem(True, where, what)
        return res
    try:
        nav = load_nav(root, spec)
    except SeafloorError as e:
        res.problem(True, "navigation", str(e))
        nav = None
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
            res.problem(False, ex[0] if ex else "navigation", f"{reason}: {n}"
                        + (f" (also {', '.join(ex[1:3])})" if len(ex) > 1 else ""))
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
            missing = [n for n in names if not (folder / n).is_file()]
            if missing and not folder.is_dir():
                # A navigation-only dive (e.g. `seafloor simulate --no-images`, or images not yet copied off):
                # navigation can be processed, so this is not fatal for check.
                res.problem(False, str(folder), f"image folder not found: {len(missing)} of {len(names)} paired images "
                                                f"are not on disk (navigation only: the stereo and meshing stages "
                                                f"cannot run)")
            elif missing:
                res.problem(len(missing) == len(names), str(folder), f"{len(missing)} of {len(names)} paired images "
                                                                     f"are not on disk, e.g. {missing[0]}")
            vis = _vis_names(root, spec) if spec.nav.format == "acfr_raw" else set()
            if vis and spec.images.format == "acfr":
                from pipeline.formats.acfr_images import is_acfr_image_name, parse_acfr_image_name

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
    try:
        calib = load_calibration(root, spec)
        res.calibration = calibration_summary(calib)
        res.calibration["file"] = spec.calibration.file
        c = res.calibration
        if c["rect_vertical_error_px"] > 0.5:
            res.problem(False, spec.calibration.file, f"rectification vertical error {c['rect_vertical_error_px']:.2f}"
                        " px (expected < 0.5)")
        if min(c["rect_roi_fraction"]) < 0.3:
            res.problem(False, spec.calibration.file, f"rectified valid area only {min(c['rect_roi_fraction']):.0%} "
                        "of the image; check the extrinsics")
        if _check_image_size(res, root, spec, calib) and n_image_pairs > 0:
            try:
                pairs = _load_pairs_for_check(root / spec.images.folder, nav.images if nav else None,
                                              spec.images.bayer, n_image_pairs)
            except SeafloorError as e:  # an unreadable image is the images' problem, not the calibration's
                res.problem(False, "images", str(e))
                pairs = []
            if pairs:
                fe = feature_rectification_error(calib, pairs)
                c["features"] = fe
                if fe["n_matches"] >= 20 and fe["dy_median_px"] > 1.0:
                    res.problem(False, spec.calibration.file,
                                f"rectified SIFT matches have a median vertical disparity of {fe['dy_median_px']:.2f} px "
                                f"over {fe['n_pairs']} pairs (expected < 1 px): the calibration does not fit the images")
    except SeafloorError as e:
        res.problem(True, spec.calibration.file, str(e))
    return res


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
    from pipeline.formats.load import raw_nav_files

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


def _check_image_size(res: CheckResult, root: Path, spec, calib) -> bool:
    """True when the first image matches the calibration's size."""
    from pipeline.formats.load import list_image_files

    folder = root / spec.images.folder
    names = list_image_files(folder)
    if not names:
        return False
    import cv2

    img = cv2.imread(str(folder / names[0]), cv2.IMREAD_UNCHANGED)
    if img is None:
        res.problem(False, str(folder / names[0]), "cannot be read as an image")
        return False
    size = (img.shape[1], img.shape[0])
    res.calibration["first_image"] = {"name": names[0], "size": list(size), "dtype": str(img.dtype)}
    if tuple(size) != tuple(calib.image_size):
        res.problem(True, str(folder / names[0]), f"image is {size[0]}x{size[1]} px but the calibration is for "
                    f"{calib.image_size[0]}x{calib.image_size[1]}")
        return False
    return True


def _fmt_t(t: float) -> str:
    import datetime as dt

    if not np.isfinite(t):
        return "-"
    return dt.datetime.fromtimestamp(t, tz=dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def format_check(res: CheckResult) -> str:
    """The human summary that `seafloor check` prints."""
    out = [f"dive {res.root}"]
    if res.streams:
        out.append(f"  {'sensor':<12} {'count':>7} {'rate Hz':>8} {'span s':>9}  {'start (UTC)':<23} {'gaps':>4}"
                   f" {'largest':>8}  notes")
        for s in res.streams:
            out.append(f"  {s.name:<12} {s.count:>7} {s.rate_hz:>8.2f} {s.span_s:>9.1f}  {_fmt_t(s.start_s):<23} "
                       f"{s.n_gaps:>4} {s.largest_gap_s:>7.1f}s  {s.extra}")
    out.append(f"  image pairs: {res.n_pairs}; unpaired images: {res.n_unpaired}"
               + (f" (e.g. {', '.join(res.unpaired[:3])})" if res.unpaired else ""))
    c = res.calibration
    if c:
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
