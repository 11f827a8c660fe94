"""What `seafloor check` looks at besides the readers: image headers, calibration numbers, navigation plausibility.

Each check counts what it finds per kind with a few examples (a file, and its line where there is one), like the
readers' ReadReport; `pipeline/inspect_dive.py` turns the counts into the check report's problems. Nothing here
writes, and nothing may fail on what a file holds: a bad file is a finding.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

N_EXAMPLES = 5


@dataclass
class Findings:
    """Counts per kind, with up to N_EXAMPLES (where, detail) examples each, in the order found."""

    counts: dict[str, int] = field(default_factory=dict)
    examples: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    def add(self, kind: str, where: str, detail: str = "") -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        ex = self.examples.setdefault(kind, [])
        if len(ex) < N_EXAMPLES:
            ex.append((where, detail))

    def to_dict(self) -> dict:
        return {k: {"count": n, "examples": [f"{w}: {d}" if d else w for w, d in self.examples.get(k, [])]}
                for k, n in self.counts.items()}


# ------------------------------------------------------------------------------------------------ image headers

@dataclass(frozen=True)
class ImageHeader:
    width: int
    height: int
    channels: int
    dtype: str  # e.g. uint16
    format: str  # tiff, png, other

    @property
    def type(self) -> str:
        return f"{self.dtype} x{self.channels}"


class BadImage(Exception):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind, self.detail = kind, detail


ZERO_BYTE, TRUNCATED, UNREADABLE = "zero-byte image", "truncated image", "unreadable image"
WRONG_SIZE, WRONG_TYPE, MISSING_RIGHT = "wrong image size", "wrong image type", "missing right image"

_TIFF_FMT = {1: "B", 2: "B", 3: "H", 4: "I", 6: "b", 7: "B", 8: "h", 9: "i", 11: "f", 12: "d", 13: "I", 16: "Q",
             17: "q", 18: "Q"}
_TIFF_TAGS = {256, 257, 258, 259, 273, 277, 279, 284, 322, 323, 324, 325, 339}


def read_image_header(path: Path) -> ImageHeader:
    """Size, channels and sample type of an image from its header, without decoding it; BadImage when the file is
    empty, cut short (its header or image data runs past its end) or not an image.

    TIFF: the first IFD's tags; the strips (or tiles) must lie inside the file, and uncompressed strips must hold
    width x height x samples x bits / 8 bytes. PNG: IHDR, and the IEND chunk must end the file. Anything else is
    decoded with OpenCV.
    """
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(32)
            if size == 0:
                raise BadImage(ZERO_BYTE, "the file is empty (0 bytes)")
            if head[:4] in (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"):
                return _tiff_header(f, size, head)
            if head[:8] == b"\x89PNG\r\n\x1a\n":
                return _png_header(f, size, head)
    except OSError as e:
        raise BadImage(UNREADABLE, f"cannot be read ({e.strerror})") from None
    from pipeline.inspect_dive import read_image

    img = read_image(path)
    if img is None:
        raise BadImage(UNREADABLE, f"not an image OpenCV can decode (starts with {head[:8]!r})")
    return ImageHeader(img.shape[1], img.shape[0], 1 if img.ndim == 2 else img.shape[2], str(img.dtype), "other")


def _tiff_header(f, size: int, head: bytes) -> ImageHeader:
    bo = "<" if head[:2] == b"II" else ">"
    big = struct.unpack(bo + "H", head[2:4])[0] == 43
    if big:
        if len(head) < 16:
            raise BadImage(TRUNCATED, f"{size} bytes: the BigTIFF header is cut short")
        ifd, cnt_fmt, ent, val_fmt = struct.unpack(bo + "Q", head[8:16])[0], "Q", 20, "Q"
    else:
        if len(head) < 8:
            raise BadImage(TRUNCATED, f"{size} bytes: the TIFF header is cut short")
        ifd, cnt_fmt, ent, val_fmt = struct.unpack(bo + "I", head[4:8])[0], "H", 12, "I"
    if ifd < 8:
        raise BadImage(UNREADABLE, f"TIFF directory offset {ifd} points into the header")
    if ifd >= size:
        raise BadImage(TRUNCATED, f"{size} bytes, but its TIFF directory is at byte {ifd}")
    f.seek(ifd)
    raw = f.read(struct.calcsize(cnt_fmt))
    if len(raw) < struct.calcsize(cnt_fmt):
        raise BadImage(TRUNCATED, f"{size} bytes: the TIFF directory is cut short")
    n = struct.unpack(bo + cnt_fmt, raw)[0]
    if not 0 < n < 4096:
        raise BadImage(UNREADABLE, f"TIFF directory with {n} entries")
    block = f.read(n * ent)
    if len(block) < n * ent:
        raise BadImage(TRUNCATED, f"{size} bytes: the TIFF directory ({n} entries at byte {ifd}) is cut short")
    csz = 8 if big else 4
    tags: dict[int, tuple] = {}
    for i in range(n):
        e = block[i * ent:(i + 1) * ent]
        tag, typ = struct.unpack(bo + "HH", e[:4])
        fmt = _TIFF_FMT.get(typ)
        if tag not in _TIFF_TAGS or fmt is None:
            continue
        count = struct.unpack(bo + ("Q" if big else "I"), e[4:4 + csz])[0]
        nbytes = struct.calcsize(fmt) * count
        if count > 10_000_000:
            raise BadImage(UNREADABLE, f"TIFF tag {tag} claims {count} values")
        if nbytes <= csz:
            data = e[4 + csz:4 + csz + nbytes]
        else:
            off = struct.unpack(bo + val_fmt, e[4 + csz:4 + 2 * csz])[0]
            if off + nbytes > size:
                raise BadImage(TRUNCATED, f"{size} bytes, but its TIFF tag {tag} runs to byte {off + nbytes}")
            f.seek(off)
            data = f.read(nbytes)
        tags[tag] = struct.unpack(f"{bo}{count}{fmt}", data)
    w, h = (tags.get(256) or (0,))[0], (tags.get(257) or (0,))[0]
    if not w or not h:
        raise BadImage(UNREADABLE, "TIFF without an image width and height")
    spp = (tags.get(277) or (1,))[0]
    bits = (tags.get(258) or (1,))[0]
    sfmt = (tags.get(339) or (1,))[0]
    comp = (tags.get(259) or (1,))[0]
    tiled = 322 in tags
    offs = tags.get(324 if tiled else 273)
    cnts = tags.get(325 if tiled else 279)
    if not offs:
        raise BadImage(UNREADABLE, "TIFF without image data (no strip or tile offsets)")
    need = w * h * spp * bits // 8
    if cnts:
        end = max(o + c for o, c in zip(offs, cnts))
        if end > size:
            raise BadImage(TRUNCATED, f"{size} bytes, but its image data runs to byte {end}")
    if comp == 1 and not tiled:
        have = sum(cnts) if cnts else size - min(offs)
        if have < need:
            raise BadImage(TRUNCATED, f"{size} bytes: uncompressed {w}x{h} x{spp} at {bits} bits needs {need} "
                                      f"bytes of image data, it holds {have}")
    kind = {1: "uint", 2: "int", 3: "float"}.get(sfmt, "uint")
    return ImageHeader(int(w), int(h), int(spp), f"{kind}{bits}", "tiff")


def _png_header(f, size: int, head: bytes) -> ImageHeader:
    if len(head) < 26 or head[12:16] != b"IHDR":
        raise BadImage(TRUNCATED if len(head) < 26 else UNREADABLE, f"{size} bytes: PNG without its IHDR header")
    w, h = struct.unpack(">II", head[16:24])
    depth, ctype = head[24], head[25]
    f.seek(max(0, size - 12))
    if f.read(12)[4:8] != b"IEND":
        raise BadImage(TRUNCATED, f"{size} bytes: the PNG does not end with its IEND chunk")
    return ImageHeader(int(w), int(h), {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(ctype, 1),
                       "uint16" if depth == 16 else "uint8", "png")


@dataclass
class ImageScan:
    """The headers of a dive's paired images and what is wrong with them."""

    n_pairs: int = 0
    n_checked: int = 0
    usable_pairs: int = 0
    size: tuple[int, int] | None = None  # the most common size of the left images
    types: dict[str, str] = field(default_factory=dict)  # side -> most common type
    findings: Findings = field(default_factory=Findings)
    bad_pairs: list[int] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"pairs": self.n_pairs, "checked": self.n_checked, "usable_pairs": self.usable_pairs,
                "size": list(self.size) if self.size else None, "types": dict(self.types),
                "problems": self.findings.to_dict()}


def scan_image_headers(folder: Path, left: list[str], right: list[str]) -> dict[str, ImageHeader | BadImage | None]:
    """Header (or BadImage, or None when not on disk) of every image of the pairs, by name."""
    out: dict[str, ImageHeader | BadImage | None] = {}
    for name in [*left, *right]:
        if name in out:
            continue
        p = folder / name
        if in_bag(p):
            out[name] = _bag_image_header(p)
            continue
        if not p.is_file():
            out[name] = None
            continue
        try:
            out[name] = read_image_header(p)
        except BadImage as e:
            out[name] = e
    return out


def in_bag(path: Path) -> bool:
    from core.image_source import in_bag as inside

    return inside(path)


def _bag_image_header(path: Path) -> ImageHeader | BadImage:
    """An image message's size and type: decoded (a raw message's header fields could lie about its data)."""
    from core.errors import SensorDataError
    from core.image_source import read_bag_image

    try:
        img = read_bag_image(path)
    except SensorDataError as e:
        return BadImage(UNREADABLE, str(e).split(": ", 1)[-1])
    return ImageHeader(img.shape[1], img.shape[0], 1 if img.ndim == 2 else img.shape[2], str(img.dtype), "rosbag")


def majority(headers: dict, names: list[str], key) -> object | None:
    from collections import Counter

    vals = Counter(key(h) for n in names if isinstance(h := headers.get(n), ImageHeader))
    return vals.most_common(1)[0][0] if vals else None


def classify_images(headers: dict, left: list[str], right: list[str], rel_folder: str,
                    size_left: tuple[int, int] | None, size_right: tuple[int, int] | None,
                    size_from: str) -> ImageScan:
    """Count the bad images of the pairs by kind; a pair with any bad (or missing) image is not usable.

    size_left/right: the size every image must have (the calibration's, or the most common one); size_from says
    which, for the messages. An image's type (sample type and channels) must be its camera's most common one.
    """
    res = ImageScan(n_pairs=len(left), n_checked=sum(1 for h in headers.values() if h is not None))
    res.size = majority(headers, left, lambda h: (h.width, h.height))
    for side, names in (("left", left), ("right", right)):
        t = majority(headers, names, lambda h: h.type)
        if t:
            res.types[side] = t
    for i, (ln, rn) in enumerate(zip(left, right)):
        ok = True
        for side, name, want in (("left", ln, size_left), ("right", rn, size_right)):
            h = headers.get(name)
            where = f"{rel_folder}/{name}"
            if h is None:
                ok = False
                if side == "right" and headers.get(ln) is not None:
                    res.findings.add(MISSING_RIGHT, f"{rel_folder}/{ln}", f"its right image {name} is not on disk")
                continue
            if isinstance(h, BadImage):
                res.findings.add(h.kind, where, h.detail)
                ok = False
                continue
            if want is not None and (h.width, h.height) != tuple(want):
                res.findings.add(WRONG_SIZE, where, f"{h.width}x{h.height} px, {size_from} {want[0]}x{want[1]}")
                ok = False
            elif res.types.get(side) and h.type != res.types[side]:
                res.findings.add(WRONG_TYPE, where, f"{h.type}, the other {side} images are {res.types[side]}")
                ok = False
        if ok:
            res.usable_pairs += 1
        else:
            res.bad_pairs.append(i)
    return res


# ---------------------------------------------------------------------------------------- calibration numbers

def _rotation_error(R: np.ndarray) -> str | None:
    if not np.all(np.isfinite(R)):
        return "has non-finite values"
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if err > 1e-4 or abs(det - 1) > 1e-4:
        return f"is not a rotation (max |R R^T - I| = {err:.3g}, det = {det:.4f})"
    return None


def acfr_calib_layout(path: Path) -> tuple[np.ndarray, list[int], int] | None:
    """(values, line of each value, distortion terms per camera) of an ACFR .calib, or None when it is not a
    layout the reader accepts (it then says why itself)."""
    vals: list[float] = []
    lines: list[int] = []
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    for lineno, line in enumerate(text.splitlines(), 1):
        for tok in line.split():
            try:
                vals.append(float(tok))
            except ValueError:
                return None
            lines.append(lineno)
    if len(vals) not in (55, 57, 100):
        return None
    return np.array(vals), lines, 4 if len(vals) == 55 else 5


def acfr_calib_numbers(path: Path, rel: str) -> list[tuple[str, str]]:
    """(file:line, what) for every impossible number of an ACFR .calib: non-finite values, non-positive focal
    lengths, a rotation that is not one, a zero baseline."""
    lay = acfr_calib_layout(path)
    if lay is None:
        return []
    v, lines, nd = lay
    per = 2 + 9 + nd + 9 + 3
    out: list[tuple[str, str]] = []
    Rs, ts = [], []
    for c, side in enumerate(("left", "right")):
        o = 1 + c * per
        fields = {"image size": (o, 2), "camera matrix": (o + 2, 9), "distortion": (o + 11, nd),
                  "rotation": (o + 11 + nd, 9), "translation": (o + 20 + nd, 3)}
        cam = f"camera {c + 1} ({side})"
        bad = False
        for fname, (a, n) in fields.items():
            nonfinite = [k for k in range(a, a + n) if not math.isfinite(v[k])]
            if nonfinite:
                k = nonfinite[0]
                out.append((f"{rel}:{lines[k]}", f"{cam} {fname} holds {v[k]} (not a finite number)"))
                bad = True
        if bad:
            continue
        for k, axis in ((o + 2, "fx"), (o + 6, "fy")):
            if v[k] <= 0:
                out.append((f"{rel}:{lines[k]}", f"{cam} focal length {axis} = {v[k]:g} px is not positive"))
        R = v[o + 11 + nd:o + 20 + nd].reshape(3, 3)
        why = _rotation_error(R)
        if why:
            out.append((f"{rel}:{lines[o + 11 + nd]}", f"{cam} rotation {why}"))
        Rs.append(R)
        ts.append(v[o + 20 + nd:o + 23 + nd])
    if len(Rs) == 2 and not any("rotation" in w for _, w in out):
        t = ts[1] - Rs[1] @ Rs[0].T @ ts[0]
        if float(np.linalg.norm(t)) < 1e-9:
            k = 1 + per + 20 + nd
            out.append((f"{rel}:{lines[k]}", f"the stereo baseline is zero (camera 2 translation "
                                             f"{' '.join(f'{x:g}' for x in v[k:k + 3])} m)"))
    return out


def acfr_calib_size_line(path: Path) -> int | None:
    lay = acfr_calib_layout(path)
    return None if lay is None else lay[1][1]


def yaml_key_line(path: Path, keys: list[tuple[str | None, str]]) -> int | None:
    """Line of the first (section, key) found: `key:` after the line `section:` (anywhere when section is None)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None

    def find(key: str, start: int = 0) -> int | None:
        pat = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*:")
        return next((i for i in range(start, len(text)) if pat.match(text[i])), None)

    for section, key in keys:
        start = 0
        if section is not None:
            s = find(section)
            if s is None:
                continue
            start = s + 1
        i = find(key, start)
        if i is not None:
            return i + 1
    return None


_YAML_FIELDS = {
    "left camera matrix": [("left", "camera_matrix"), (None, "M1")],
    "right camera matrix": [("right", "camera_matrix"), (None, "M2")],
    "left distortion": [("left", "distortion_coefficients"), (None, "D1")],
    "right distortion": [("right", "distortion_coefficients"), (None, "D2")],
    "rotation": [("extrinsics", "rotation_matrix"), (None, "R")],
    "translation": [("extrinsics", "translation_vector"), (None, "T")],
    "image size": [("left", "image_width"), (None, "image_width")],
}


def calibration_object_numbers(calib, path: Path, rel: str, fmt: str) -> list[tuple[str, str]]:
    """(file:line, what) for impossible numbers of a loaded calibration (what a reader let through: NaN
    distortion or translation, a zero baseline)."""
    out: list[tuple[str, str]] = []

    def where(fname: str) -> str:
        line = (yaml_key_line(path, _YAML_FIELDS[fname]) if fmt == "opencv_yaml" else None)
        return f"{rel}:{line}" if line else rel

    for side, K, D in (("left", calib.K_left, calib.dist_left), ("right", calib.K_right, calib.dist_right)):
        if not np.all(np.isfinite(K)):
            out.append((where(f"{side} camera matrix"), f"{side} camera matrix holds non-finite values"))
        elif K[0, 0] <= 0 or K[1, 1] <= 0:
            out.append((where(f"{side} camera matrix"), f"{side} focal length fx = {K[0, 0]:g}, fy = {K[1, 1]:g} px "
                                                        "is not positive"))
        if not np.all(np.isfinite(D)):
            out.append((where(f"{side} distortion"), f"{side} distortion holds non-finite values"))
    why = _rotation_error(np.asarray(calib.right_R_left, dtype=float))
    if why:
        out.append((where("rotation"), f"left-to-right rotation {why}"))
    t = np.asarray(calib.right_t_left_m, dtype=float)
    if not np.all(np.isfinite(t)):
        out.append((where("translation"), "left-to-right translation holds non-finite values"))
    elif float(np.linalg.norm(t)) < 1e-9:
        out.append((where("translation"), "the stereo baseline is zero"))
    return out


def calibration_size_where(path: Path, rel: str, fmt: str) -> str:
    line = acfr_calib_size_line(path) if fmt == "acfr_calib" else yaml_key_line(path, _YAML_FIELDS["image size"])
    return f"{rel}:{line}" if line else rel


# -------------------------------------------------------------------------------------- navigation plausibility

_LINE_RE = re.compile(r"^\ufeff?([A-Za-z0-9_]+):\s*([-+0-9.eE]+)(.*)$")
_HEADING_KEY = {"PHINS_COMPASS": re.compile(r"(?:^|\s)h:\s*(\S+)"), "RDI": re.compile(r"(?:^|\s)h:\s*(\S+)"),
                "3DM": re.compile(r"(?i)(?:^|\s)heading:\s*(\S+)")}
_STAMPED = ("PAROSCI", "PHINS_COMPASS", "3DM", "RDI", "SSBL_FIX")


@dataclass
class LogIndex:
    """Where each reading of the ACFR logs is (file:line by label and millisecond stamp), and raw headings."""

    where: dict[tuple[str, int], str] = field(default_factory=dict)
    headings: list[tuple[str, float, str]] = field(default_factory=list)  # (label, deg, file:line)

    def at(self, label: str, stamp_s: float) -> str:
        return self.where.get((label, int(round(stamp_s * 1000))), f"{label} at stamp {stamp_s:.3f}")


def index_logs(paths: list[Path]) -> LogIndex:
    """Scan the logs as the reader does (its line numbers: str.splitlines), keeping only where readings are."""
    idx = LogIndex()
    for p in paths:
        try:
            lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            continue
        for lineno, raw in enumerate(lines, 1):
            m = _LINE_RE.match(raw.strip())
            if not m or m.group(1) not in _STAMPED:
                continue
            label = m.group(1)
            try:
                t = float(m.group(2))
            except ValueError:
                continue
            where = f"{p}:{lineno}"
            idx.where.setdefault((label, int(round(t * 1000))), where)
            hk = _HEADING_KEY.get(label)
            if hk and (h := hk.search(" " + m.group(3))):
                try:
                    idx.headings.append((label, float(h.group(1)), where))
                except ValueError:
                    pass
    return idx


def depth_findings(stamp_s: np.ndarray, depth_m: np.ndarray, where, limits) -> Findings:
    """Depths the vehicle cannot be at, and steps faster than it can climb or dive (plus 0.5 m of noise)."""
    f = Findings()
    t, d = np.asarray(stamp_s, float), np.asarray(depth_m, float)
    for i in np.flatnonzero(d < limits.min_depth_m):
        f.add("depth above the surface", where(t[i]), f"{d[i]:.2f} m (limits.min_depth_m {limits.min_depth_m:g})")
    for i in np.flatnonzero(d > limits.max_depth_m):
        f.add("depth beyond the vehicle's rating", where(t[i]),
              f"{d[i]:.2f} m (limits.max_depth_m {limits.max_depth_m:g})")
    if len(t) > 1:
        dt, dd = np.diff(t), np.diff(d)
        for k in np.flatnonzero((dt > 0) & (np.abs(dd) > limits.max_vertical_speed_mps * dt + 0.5)):
            f.add("depth jump", where(t[k + 1]), f"{dd[k]:+.2f} m in {dt[k]:.2f} s (limits.max_vertical_speed_mps "
                                                 f"{limits.max_vertical_speed_mps:g})")
    return f


def heading_findings(headings: list[tuple[str, float, str]]) -> Findings:
    f = Findings()
    for label, h, where in headings:
        if not (0.0 <= h < 360.0) and math.isfinite(h):
            f.add("heading outside [0, 360) deg", where, f"{label} heading {h:g}")
    return f


def usbl_findings(nav, body_T_sensors: dict, limits, where, nav_cfg=None) -> tuple[Findings, str | None]:
    """USBL fixes whose slant range is shorter than the vehicle's depth below the surface by more than range
    noise explains (3 x nav.usbl_range_sigma_m, plus 5 m for the ship's transducer depth and 2 % for the sound
    speed), and fixes far from dead reckoning once its drift is removed (a running median of the fix-minus-DR
    offsets over 9 fixes). Returns the findings and a note when dead reckoning could not be computed."""
    import logging

    from navigation.config import NavConfig

    nav_cfg = nav_cfg or NavConfig()
    f = Findings()
    u = nav.usbl
    if u is None or len(u.stamp_s) == 0:
        return f, None
    t = np.asarray(u.stamp_s, float)
    dep_t, dep = nav.depth.stamp_s, nav.depth.depth_m
    if len(dep_t):
        d_at = np.interp(t, dep_t, dep)
        sr = np.asarray(u.slant_range_m, float)
        tol = 3 * nav_cfg.usbl_range_sigma_m + 5.0 + 0.02 * np.abs(d_at)
        for i in np.flatnonzero(np.isfinite(sr) & (sr < np.abs(d_at) - tol)):
            f.add("USBL slant range shorter than the depth", where(t[i]),
                  f"slant range {sr[i]:.1f} m, vehicle depth {d_at[i]:.1f} m, noise allowed {tol[i]:.1f} m")
    if len(t) < 3 or len(nav.dvl.stamp_s) < 2 or len(nav.attitude.stamp_s) < 2:
        return f, None
    from navigation.dead_reckoning import dead_reckon

    inside = (t >= nav.dvl.stamp_s[0]) & (t <= nav.dvl.stamp_s[-1]) & np.all(np.isfinite(u.position_ned_m[:, :2]),
                                                                              axis=1)
    if inside.sum() < 3:
        return f, None
    dr_log = logging.getLogger("navigation.dead_reckoning")
    old = dr_log.level
    dr_log.setLevel(logging.WARNING)
    try:
        dr = dead_reckon(nav, body_T_sensors, nav_cfg, extra_stamps_s=t[inside])
    except Exception as e:  # noqa: BLE001 - a check must report, not fail; the nav stages will say more
        return f, f"USBL against dead reckoning not checked ({type(e).__name__}: {e})"
    finally:
        dr_log.setLevel(old)
    ti = t[inside]
    T = dr.body.world_T_x[dr.index_of(ti)]
    arm = body_T_sensors.get("usbl", np.eye(4))[:3, 3]
    pred = T[:, :2, 3] + (T[:, :3, :3] @ arm)[:, :2]
    r = u.position_ned_m[inside, :2] - pred
    half = 4
    med = np.array([np.median(r[max(0, k - half):k + half + 1], axis=0) for k in range(len(r))])
    dev = np.linalg.norm(r - med, axis=1)
    thr = max(limits.usbl_max_dr_distance_m, 5 * 1.4826 * float(np.median(dev)))
    rows = np.flatnonzero(inside)
    for k in np.flatnonzero(dev > thr):
        f.add("USBL fix far from dead reckoning", where(t[rows[k]]),
              f"{dev[k]:.1f} m from dead reckoning after its drift (threshold {thr:.1f} m)")
    return f, None
