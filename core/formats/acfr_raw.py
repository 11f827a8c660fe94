"""ACFR `*.RAW.auv` navigation logs: writer and tolerant reader.

One line per sensor reading: a label with a colon, the logger stamp (UTC epoch s, 3 decimals, so 1 ms quantisation),
then fields, some positional and most `key:value` or `key: value`. Line types (docs/formats.md has the details):

    RDI: <t> alt:<m> r1:<m> r2: r3: r4: h:<deg> p:<deg> r:<deg> vx:<m/s> vy: vz: nx: ny: nz: COG: SOG: bt_status:<int>
         h_true: p_gimbal: sv:<m/s>
    PAROSCI: <t> <depth m>
    PHINS_COMPASS: <t> r: <deg> p: <deg> h: <deg> std_r: <deg> std_p: <deg> std_h: <deg>
    3DM: <t> Roll: <deg> Pitch: <deg> Heading: <deg> Ax: Ay: Az: Rx: Ry: Rz: iR: ...
    SSBL_FIX: <t> ship_x: <m N> ship_y: <m E> target_x: <m N> target_y: <m E> target_z: <m depth> target_hr: <m>
              target_sr: <m> target_bearing: <deg>
    VIS: <t> [<image t>] <filename> exp: <us>
    GPS_FIX: <t> north: <m> east: <m> [lat: <deg> lon: <deg>]     (seafloor extension; ACFR's GPS layout is unknown)

RDI velocities are the DVL's bottom-track velocity in the DVL's axes (body axes when the DVL is mounted aligned;
the navigation stages rotate them with dive.yaml's body_T_dvl, unless RawReadOptions.body_R_dvl does it here);
an invalid ping has bt_status != 0 and/or the -32.768 m/s sentinel in vx/vy/vz. Altitude 0 means unknown.
The reader keeps invalid pings with `valid=False` (sentinel velocities become NaN) and altitude 0 becomes NaN.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.measurements import (AttitudeSamples, DepthSamples, DvlSamples, GpsFixes,
                                     NavMeasurements, ReadReport, UsblFixes)
from core.atomic import atomic_open
from core.errors import SensorDataError

logger = logging.getLogger(__name__)

DVL_INVALID_MPS = -32.768
"""RDI's invalid-velocity sentinel; acfr-lcm compares with -32.786 (a typo), which the reader also accepts."""
DVL_BEAM_ANGLE_DEG = 30.0
"""Janus beam angle used to write beam ranges r1-r4 from the altitude."""


def interp_attitude(att: AttitudeSamples, stamp_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, heading (rad) interpolated at `stamp_s`, heading unwrapped first; heading in [0, 2 pi)."""
    t = np.asarray(stamp_s, dtype=float)
    if len(att.stamp_s) == 0:
        return np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
    r = np.interp(t, att.stamp_s, att.roll_rad)
    p = np.interp(t, att.stamp_s, att.pitch_rad)
    h = np.mod(np.interp(t, att.stamp_s, np.unwrap(att.heading_rad)), 2 * np.pi)
    return r, p, h


def _g(x: float, digits: int) -> str:
    if not np.isfinite(x):
        return "nan"
    s = f"{x:.{digits}f}"
    return "0" if s.lstrip("-").strip("0.") == "" else s.rstrip("0").rstrip(".") if "." in s else s


def write_raw_auv(path: str | os.PathLike, nav: NavMeasurements, *, dvl_attitude: AttitudeSamples | None = None,
                  image_exposure_us: float = 4000, body_R_dvl: np.ndarray | None = None,
                  local_frame=None, right_stamps_s: Sequence[float] | None = None) -> None:
    """Write `nav` as an ACFR `.RAW.auv` log, lines sorted by time (atomically).

    Args:
        nav: measurements; DVL velocities are in body axes, angles in rad.
        dvl_attitude: the DVL's own compass for the RDI h/p/r fields (default: nav.attitude interpolated).
        image_exposure_us: the `exp:` field of the VIS lines.
        body_R_dvl: DVL mounting rotation; the log then holds DVL-axis velocities v_dvl = body_R_dvl^T v_body
            (the reader undoes it with dive.yaml's body_T_dvl).
        local_frame: a `core.geo.LocalFrame`; when given, GPS_FIX lines also carry lat:/lon:.
        right_stamps_s: the right images' times (default: parsed from the right names, else the left time).

    Stamps are written with 3 decimals (1 ms), as ACFR loggers do.
    """
    rows: list[tuple[float, int, str]] = []
    dvl = nav.dvl
    if len(dvl.stamp_s):
        r, p, h = interp_attitude(dvl_attitude if dvl_attitude is not None else nav.attitude, dvl.stamp_s)
        v = np.asarray(dvl.velocity_body_mps, dtype=float)
        if body_R_dvl is not None:
            v = v @ np.asarray(body_R_dvl, dtype=float)  # rows: (R^T v)^T = v^T R
        beam = 1.0 / math.cos(math.radians(DVL_BEAM_ANGLE_DEG))
        for i, t in enumerate(dvl.stamp_s):
            alt = float(dvl.altitude_m[i])
            alt = 0.0 if not np.isfinite(alt) else alt
            ok = bool(dvl.valid[i]) and np.all(np.isfinite(v[i]))
            vx, vy, vz = (v[i] if ok else (DVL_INVALID_MPS,) * 3)
            rr = alt * beam
            hd = math.degrees(h[i])
            rows.append((float(t), 0, (
                f"RDI: {t:.3f} alt:{_g(alt, 3)} r1:{_g(rr, 3)} r2:{_g(rr, 3)} r3:{_g(rr, 3)} r4:{_g(rr, 3)} "
                f"h:{_g(hd, 4)} p:{_g(math.degrees(p[i]), 4)} r:{_g(math.degrees(r[i]), 4)} "
                f"vx:{_g(vx, 5)} vy:{_g(vy, 5)} vz:{_g(vz, 5)} nx:0 ny:0 nz:0 COG:0 SOG:0 "
                f"bt_status:{0 if ok else 1} h_true:{_g(hd, 4)} p_gimbal:0 sv:1500")))
    for t, d in zip(nav.depth.stamp_s, nav.depth.depth_m):
        rows.append((float(t), 1, f"PAROSCI: {t:.3f} {_g(float(d), 4)}"))
    att = nav.attitude
    label = "3DM" if att.source == "3DM" else "PHINS_COMPASS"
    for t, r_, p_, h_ in zip(att.stamp_s, att.roll_rad, att.pitch_rad, att.heading_rad):
        hd = math.degrees(float(h_)) % 360.0
        if label == "3DM":
            rows.append((float(t), 2, f"3DM: {t:.3f} Roll: {_g(math.degrees(r_), 5)} "
                                      f"Pitch: {_g(math.degrees(p_), 5)} Heading: {_g(hd, 5)}"))
        else:
            rows.append((float(t), 2, f"PHINS_COMPASS: {t:.3f} r: {_g(math.degrees(r_), 5)} "
                                      f"p: {_g(math.degrees(p_), 5)} h: {_g(hd, 5)} std_r: 0 std_p: 0 std_h: 0"))
    if nav.usbl is not None:
        u = nav.usbl
        for i, t in enumerate(u.stamp_s):
            n, e, z = (float(x) for x in u.position_ned_m[i])
            sn, se = (float(x) for x in u.ship_ne_m[i])
            hr = math.hypot(n - sn, e - se)
            sr = float(u.slant_range_m[i])
            if not np.isfinite(sr):
                sr = math.hypot(hr, z)
            br = float(u.bearing_rad[i])
            brd = math.degrees(br) % 360.0 if np.isfinite(br) else math.degrees(math.atan2(e - se, n - sn)) % 360.0
            rows.append((float(t), 3, f"SSBL_FIX: {t:.3f} ship_x: {_g(sn, 3)} ship_y: {_g(se, 3)} "
                                      f"target_x: {_g(n, 3)} target_y: {_g(e, 3)} target_z: {_g(z, 3)} "
                                      f"target_hr: {_g(hr, 3)} target_sr: {_g(sr, 3)} "
                                      f"target_bearing: {_g(brd, 3)}"))
    if nav.gps is not None:
        g = nav.gps
        latlon = None
        if local_frame is not None and len(g.stamp_s):
            latlon = local_frame.to_lat_lon(g.position_ne_m[:, 0], g.position_ne_m[:, 1])
        for i, t in enumerate(g.stamp_s):
            s = f"GPS_FIX: {t:.3f} north: {_g(g.position_ne_m[i, 0], 3)} east: {_g(g.position_ne_m[i, 1], 3)}"
            if latlon is not None:
                s += f" lat: {latlon[0][i]:.9f} lon: {latlon[1][i]:.9f}"
            rows.append((float(t), 4, s))
    if nav.images is not None:
        from core.formats.acfr_images import parse_acfr_image_name

        im = nav.images
        for i, t in enumerate(im.stamp_s):
            if right_stamps_s is not None:
                tr = float(right_stamps_s[i])
            else:
                try:
                    tr = parse_acfr_image_name(im.right[i])[0]
                except ValueError:
                    tr = float(t)
            for ts, name in ((float(t), im.left[i]), (tr, im.right[i])):
                rows.append((ts, 5, f"VIS: {ts:.3f} [{ts:.3f}] {name} exp: {_g(image_exposure_us, 1)}"))
    rows.sort(key=lambda r: (round(r[0], 3), r[1]))
    with atomic_open(path, "w", encoding="utf-8") as f:
        for _, _, line in rows:
            f.write(line + "\n")


# ---------------------------------------------------------------------------------------------------------- reader

ATTITUDE_PRIORITY = ("PHINS_COMPASS", "3DM", "RDI")
KNOWN_LABELS = ("RDI", "PAROSCI", "PHINS_COMPASS", "3DM", "SSBL_FIX", "VIS", "GPS_FIX")


@dataclass(frozen=True)
class RawReadOptions:
    """How to read `.RAW.auv` logs (built from dive.yaml with `RawReadOptions.from_spec`)."""

    attitude_source: str = "auto"
    """PHINS_COMPASS, 3DM, RDI, or auto (the first of those present)."""
    time_offsets_s: dict = field(default_factory=dict)
    """Seconds added per sensor: keys dvl, depth, attitude, usbl, images, gps (missing keys are 0)."""
    body_R_dvl: tuple | None = None
    """DVL mounting rotation (3x3 nested tuple) to apply in the reader: v_body = body_R_dvl v_dvl. None by default:
    navigation/dead_reckoning.py rotates by dive.yaml's body_T_dvl itself."""
    body_R_attitude: tuple | None = None
    """Attitude sensor mounting rotation to remove from its readings (world_R_body = world_R_sensor body_R_att^T).
    None by default: navigation/dead_reckoning.py removes dive.yaml's body_T_attitude itself."""
    valid_bt_status: tuple[int, ...] = (0,)
    """RDI bt_status values meaning a valid bottom lock (oplab-written logs use 32768 for every ping)."""
    max_bad_fraction: float = 0.5
    """A file with more malformed lines than this fraction of its lines is unreadable (SensorDataError)."""
    local_frame: object | None = None
    """A core.geo.LocalFrame, needed only for GPS_FIX lines that carry lat/lon and no north/east."""

    @classmethod
    def coerce(cls, options) -> "RawReadOptions":
        """None (defaults), RawReadOptions, or a DiveSpec."""
        if options is None:
            return cls()
        return options if isinstance(options, cls) else cls.from_spec(options)

    @classmethod
    def from_spec(cls, spec, *, apply_mountings: bool = False, **overrides) -> "RawReadOptions":
        """Options from a DiveSpec: attitude source, clock offsets and origin.

        The DVL and attitude mounting rotations of dive.yaml's lever arms are NOT applied by default: the navigation
        stages apply body_T_dvl and body_T_attitude (navigation/dead_reckoning.py), and each must be applied exactly
        once. `apply_mountings=True` applies them in the reader instead (for consumers that use the lever arms'
        translations only)."""
        from core.frames import lever_arm_pose
        from core.geo import LocalFrame

        lv = spec.lever_arms
        to = spec.time_offsets_s
        offs = {"dvl": to.dvl, "depth": to.depth, "attitude": to.attitude, "usbl": to.usbl, "images": to.images}
        kw = dict(attitude_source=spec.nav.attitude_source, time_offsets_s=offs,
                  local_frame=LocalFrame(spec.origin.latitude_deg, spec.origin.longitude_deg))
        if apply_mountings:
            R_dvl = lever_arm_pose(lv.body_T_dvl[:3], lv.body_T_dvl[3:])[:3, :3]
            R_att = lever_arm_pose(lv.body_T_attitude[:3], lv.body_T_attitude[3:])[:3, :3]
            kw["body_R_dvl"] = None if np.allclose(R_dvl, np.eye(3)) else tuple(map(tuple, R_dvl))
            kw["body_R_attitude"] = None if np.allclose(R_att, np.eye(3)) else tuple(map(tuple, R_att))
        kw.update(overrides)
        return cls(**kw)


class _Malformed(Exception):
    pass


def _num(tok: str | None, what: str, required: bool = True) -> float:
    if tok is None:
        if required:
            raise _Malformed(f"missing {what}")
        return math.nan
    try:
        return float(tok)
    except ValueError:
        if required:
            raise _Malformed(f"{what} {tok!r} is not a number") from None
        return math.nan


def _tokenise(rest: list[str]) -> tuple[list[str], dict[str, str | None]]:
    """Split tokens into positional values and `key:value` / `key: value` pairs (keys lower-cased)."""
    pos: list[str] = []
    kv: dict[str, str | None] = {}
    i = 0
    while i < len(rest):
        tok = rest[i]
        if ":" in tok and not tok.startswith("["):
            key, _, val = tok.partition(":")
            if val == "":
                nxt = rest[i + 1] if i + 1 < len(rest) else None
                if nxt is not None and ":" not in nxt:
                    val = nxt
                    i += 1
                else:
                    val = None  # type: ignore[assignment]
            kv.setdefault(key.lower(), val)
        else:
            pos.append(tok)
        i += 1
    return pos, kv


def _split_line(line: str) -> tuple[str, list[str]] | None:
    """(label, tokens after the label) or None when the line has no `LABEL:` head."""
    toks = line.replace("\t", " ").split()
    if not toks:
        return None
    head = toks[0]
    if ":" not in head:
        return None
    label, _, after = head.partition(":")
    if not label or not label.replace("_", "").isalnum() or not label.isascii():
        return None
    rest = ([after] if after else []) + toks[1:]
    return label, rest


@dataclass
class _Streams:
    dvl: list = field(default_factory=list)  # (t, vx, vy, vz, alt, valid)
    rdi_att: list = field(default_factory=list)  # (t, r, p, h) deg
    depth: list = field(default_factory=list)
    phins: list = field(default_factory=list)
    dm3: list = field(default_factory=list)
    usbl: list = field(default_factory=list)  # (t, n, e, z, sn, se, sr, bearing_deg)
    gps: list = field(default_factory=list)  # (t, n, e)
    vis: list = field(default_factory=list)  # (t_image, name)
    lines: dict = field(default_factory=dict)


def _parse_file(path: Path, opt: RawReadOptions, report: ReadReport, s: _Streams) -> None:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise SensorDataError(f"{path}: no such navigation log") from None
    except IsADirectoryError:
        raise SensorDataError(f"{path}: is a folder, expected a .RAW.auv log file") from None
    n_lines = 0
    n_bad = 0
    bad_examples: list[str] = []
    hist: dict[str, list] = {}  # stream -> the last two accepted (stamp, where, undo)
    seen_vis: set[str] = set()
    if lines and lines[0].startswith("\ufeff"):
        lines[0] = lines[0][1:]
    for lineno, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line or line.startswith(("%", "#")):
            continue
        n_lines += 1
        where = f"{path}:{lineno}"
        sp = _split_line(line)
        if sp is None:
            n_bad += 1
            report.add("malformed line (no LABEL: head)", where)
            bad_examples.append(f"{lineno}: {line[:60]!r}")
            continue
        label, rest = sp
        if label not in KNOWN_LABELS:
            report.add(f"unknown label {label}", where)
            continue
        try:
            if not rest:
                raise _Malformed("no timestamp")
            t = _num(rest[0], "timestamp")
            if not math.isfinite(t) or t <= 0:
                raise _Malformed(f"timestamp {rest[0]!r} is not a positive epoch time")
            pos, kv = _tokenise(rest[1:])
            stream = label
            if label == "VIS":
                name = next((p for p in pos if not p.startswith("[")), None)
                if name is None:
                    raise _Malformed("no image filename")
                bracket = next((p for p in pos if p.startswith("[")), None)
                t_img = _num(bracket.strip("[]"), "image time") if bracket else t
                try:
                    from core.formats.acfr_images import image_side

                    stream = f"VIS_{image_side(name)}"
                except ValueError:
                    report.add("VIS image of unknown camera side (skipped)", f"{where} {name}")
                    continue
            h = hist.setdefault(stream, [])
            if h and t == h[-1][0] and label != "VIS":
                report.add(f"duplicate stamp ({label})", where)
                continue
            if h and t < h[-1][0]:
                if len(h) == 2 and t > h[0][0]:
                    # The previous reading jumped forward (a clock glitch); drop it rather than all that follow.
                    _, where_bad, undo = h.pop()
                    undo()
                    report.add(f"forward time jump ({label})", where_bad)
                else:
                    report.add(f"backwards stamp ({label})", where)
                    continue
            rec = _parse_fields(label, t, pos, kv, opt, report, where)
            if label == "VIS":
                if name in seen_vis:
                    report.add("duplicate image (VIS)", where)
                    continue
                seen_vis.add(name)
                rec = (t_img + opt.time_offsets_s.get("images", 0.0), name)
        except _Malformed as e:
            n_bad += 1
            report.add(f"malformed {label} line", where)
            bad_examples.append(f"{lineno}: {e}")
            continue
        if rec is None:
            continue
        s.lines[label] = s.lines.get(label, 0) + 1
        if label == "RDI":
            targets = [(s.dvl, rec[0]), (s.rdi_att, rec[1])]
        else:
            targets = [({"PAROSCI": s.depth, "PHINS_COMPASS": s.phins, "3DM": s.dm3, "SSBL_FIX": s.usbl,
                         "GPS_FIX": s.gps, "VIS": s.vis}[label], rec)]
        for lst, r in targets:
            lst.append(r)

        def undo(targets=targets, label=label, name=(rec[1] if label == "VIS" else None)) -> None:
            for lst, _ in targets:
                lst.pop()
            s.lines[label] -= 1
            if name is not None:
                seen_vis.discard(name)

        h.append((t, where, undo))
        del h[:-2]
    if n_lines == 0:
        raise SensorDataError(f"{path}: empty navigation log (no sensor lines)")
    if n_bad > opt.max_bad_fraction * n_lines:
        raise SensorDataError(f"{path}: unreadable: {n_bad} of {n_lines} lines are malformed (e.g. line "
                              f"{'; line '.join(bad_examples[:3])}); expected ACFR lines like "
                              "'RDI: 1418081000.123 alt:5.2 ... vx:0.5 vy:0 vz:0 ...'")
    if n_bad:
        logger.warning("%s: skipped %d malformed lines of %d (first: line %s)", path, n_bad, n_lines, bad_examples[0])


def _parse_fields(label: str, t: float, pos: list[str], kv: dict, opt: RawReadOptions, report: ReadReport,
                  where: str):
    off = opt.time_offsets_s
    if label == "RDI":
        td = t + off.get("dvl", 0.0)
        v = [_num(kv.get(k), k) for k in ("vx", "vy", "vz")]
        alt = _num(kv.get("alt"), "alt", required=False)
        bt = _num(kv.get("bt_status"), "bt_status", required=False)
        sentinel = any(abs(x - DVL_INVALID_MPS) < 1e-6 or abs(x + 32.786) < 1e-6 for x in v)
        finite = all(math.isfinite(x) for x in v)
        if not finite:
            report.add("non-finite RDI velocity (kept as invalid)", where)
        bt_ok = not math.isfinite(bt) or int(bt) in opt.valid_bt_status
        valid = finite and not sentinel and bt_ok
        if not valid and finite:
            report.add("RDI ping without valid bottom track (kept as invalid)", where)
        if not math.isfinite(alt) or alt <= 0:
            alt = math.nan
        att = (td, _num(kv.get("r"), "r", False), _num(kv.get("p"), "p", False), _num(kv.get("h"), "h", False))
        if sentinel:
            v = [math.nan] * 3  # never let -32.768 m/s leak into a solver
        return (td, *v, alt, valid), att
    if label == "PAROSCI":
        tok = pos[0] if pos else kv.get("depth")
        d = _num(tok, "depth")
        if not math.isfinite(d):
            raise _Malformed(f"depth {tok!r} is not finite")
        return (t + off.get("depth", 0.0), d)
    if label in ("PHINS_COMPASS", "3DM"):
        keys = ("r", "p", "h") if label == "PHINS_COMPASS" else ("roll", "pitch", "heading")
        vals = [_num(kv.get(k), k) for k in keys]
        if not all(math.isfinite(x) for x in vals):
            raise _Malformed(f"non-finite attitude {vals}")
        return (t + off.get("attitude", 0.0), *vals)
    if label == "SSBL_FIX":
        n, e, z = (_num(kv.get(k), k) for k in ("target_x", "target_y", "target_z"))
        if not (math.isfinite(n) and math.isfinite(e) and math.isfinite(z)):
            raise _Malformed("non-finite target position")
        sn, se = (_num(kv.get(k), k, False) for k in ("ship_x", "ship_y"))
        sr = _num(kv.get("target_sr"), "target_sr", False)
        br = _num(kv.get("target_bearing"), "target_bearing", False)
        return (t + off.get("usbl", 0.0), n, e, z, sn, se, sr if sr > 0 else math.nan, br)
    if label == "GPS_FIX":
        n = _num(kv.get("north"), "north", False)
        e = _num(kv.get("east"), "east", False)
        if not (math.isfinite(n) and math.isfinite(e)):
            lat = _num(kv.get("lat"), "lat or north", True)
            lon = _num(kv.get("lon"), "lon or east", True)
            if opt.local_frame is None:
                raise _Malformed("GPS_FIX with lat/lon only needs the dive origin (local_frame)")
            nn, ee = opt.local_frame.to_north_east(np.array([lat]), np.array([lon]))
            n, e = float(nn[0]), float(ee[0])
        return (t + off.get("gps", 0.0), n, e)
    if label == "VIS":
        return ()
    raise AssertionError(label)


def _arr(rows: list, ncol: int) -> np.ndarray:
    a = np.asarray(rows, dtype=float).reshape(-1, ncol)
    return a[np.argsort(a[:, 0], kind="stable")]


def _dedupe_sorted(a: np.ndarray, label: str, report: ReadReport) -> np.ndarray:
    """Drop rows whose stamp repeats the previous one after merging files (counted)."""
    if len(a) < 2:
        return a
    keep = np.r_[True, np.diff(a[:, 0]) > 0]
    for _ in range(int((~keep).sum())):
        report.add(f"duplicate stamp across files ({label})", "merged logs")
    return a[keep]


def attitude_from_degrees(a: np.ndarray, source: str, R_att: np.ndarray | None) -> AttitudeSamples:
    """Rows (t, roll_deg, pitch_deg, heading_deg) -> AttitudeSamples with heading wrapped to [0, 2 pi); with R_att
    (body_R_attitude) the sensor's angles are turned into the body's. Both navigation readers (RAW.auv, native)."""
    r, p, h = np.deg2rad(a[:, 1]), np.deg2rad(a[:, 2]), np.deg2rad(a[:, 3])
    if R_att is not None and len(a):
        from core.frames import rpy_to_matrix_batch

        Rw = rpy_to_matrix_batch(r, p, h) @ R_att.T
        p = -np.arcsin(np.clip(Rw[:, 2, 0], -1, 1))
        r = np.arctan2(Rw[:, 2, 1], Rw[:, 2, 2])
        h = np.arctan2(Rw[:, 1, 0], Rw[:, 0, 0])
    return AttitudeSamples(a[:, 0].copy(), r, p, np.mod(h, 2 * np.pi), source=source)


def read_raw_auv(paths: str | os.PathLike | Iterable[str | os.PathLike], options=None,
                 *, max_pair_dt_s: float = 0.01) -> tuple[NavMeasurements, ReadReport]:
    """Read one or more ACFR `.RAW.auv` logs into NavMeasurements.

    Args:
        paths: a log file or several (merged and sorted by time).
        options: RawReadOptions, or a DiveSpec (options from its attitude source, clock offsets and mountings),
            or None for defaults.
        max_pair_dt_s: left/right VIS images further apart than this are not a pair.

    Returns:
        (measurements, report). Skipped lines (malformed, duplicate or backwards stamps, unknown labels, invalid
        pings) are counted in the report with file:line examples; `measurements.report` is the same object.
    Raises:
        SensorDataError for a missing file, a file that is mostly malformed, or no usable lines at all.
    """
    opt = RawReadOptions.coerce(options)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise SensorDataError("read_raw_auv: no log files given")
    report = ReadReport()
    s = _Streams()
    for p in paths:
        _parse_file(p, opt, report, s)
    if not any(s.lines.values()):
        raise SensorDataError(f"{', '.join(map(str, paths))}: no known sensor lines (expected one of "
                              f"{', '.join(KNOWN_LABELS)})")

    dvl_a = _dedupe_sorted(_arr(s.dvl, 6), "RDI", report)
    dvl = DvlSamples(dvl_a[:, 0].copy(), dvl_a[:, 1:4].copy(), dvl_a[:, 4].copy(), dvl_a[:, 5].astype(bool))
    if opt.body_R_dvl is not None:
        dvl.velocity_body_mps = dvl.velocity_body_mps @ np.asarray(opt.body_R_dvl, dtype=float).T
    dep = _dedupe_sorted(_arr(s.depth, 2), "PAROSCI", report)
    depth = DepthSamples(dep[:, 0].copy(), dep[:, 1].copy())

    candidates = {"PHINS_COMPASS": _dedupe_sorted(_arr(s.phins, 4), "PHINS_COMPASS", report),
                  "3DM": _dedupe_sorted(_arr(s.dm3, 4), "3DM", report)}
    rdi_att = _arr(s.rdi_att, 4)
    rdi_att = rdi_att[np.all(np.isfinite(rdi_att), axis=1)]
    candidates["RDI"] = _dedupe_sorted(rdi_att, "RDI attitude", report)
    want = (opt.attitude_source or "auto").upper()
    if want == "AUTO":
        src = next((k for k in ATTITUDE_PRIORITY if len(candidates[k])), "RDI")
    else:
        if want not in candidates:
            raise SensorDataError(f"attitude_source {opt.attitude_source!r} is not one of auto, "
                                  f"{', '.join(ATTITUDE_PRIORITY)}")
        src = want
        if not len(candidates[src]):
            have = [k for k in ATTITUDE_PRIORITY if len(candidates[k])] or ["none"]
            raise SensorDataError(f"{', '.join(map(str, paths))}: attitude_source {src} has no readings; "
                                  f"present: {', '.join(have)}")
    R_att = None if opt.body_R_attitude is None else np.asarray(opt.body_R_attitude, dtype=float)
    attitude = attitude_from_degrees(candidates[src], src, R_att)

    usbl = None
    if s.usbl:
        u = _dedupe_sorted(_arr(s.usbl, 8), "SSBL_FIX", report)
        usbl = UsblFixes(u[:, 0].copy(), u[:, 1:4].copy(), u[:, 4:6].copy(), u[:, 6].copy(),
                         np.deg2rad(u[:, 7]))
    gps = None
    if s.gps:
        g = _dedupe_sorted(_arr(s.gps, 3), "GPS_FIX", report)
        gps = GpsFixes(g[:, 0].copy(), g[:, 1:3].copy())
    images = None
    if s.vis:
        from core.formats.acfr_images import pair_images

        stamps = {name: t for t, name in s.vis}
        try:
            images, unpaired = pair_images(list(stamps), max_pair_dt_s, stamps_s=stamps)
        except ValueError as e:
            raise SensorDataError(f"VIS lines: {e}") from None
        for name in unpaired:
            report.add("unpaired image (VIS)", name)
    nav = NavMeasurements(dvl, depth, attitude, usbl, gps, images, report)
    logger.info("read_raw_auv: %s; attitude from %s",
                ", ".join(f"{k} {v}" for k, v in sorted(s.lines.items())), src)
    return nav, report
