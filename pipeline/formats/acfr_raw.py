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

RDI velocities are the DVL's bottom-track velocity in the DVL's axes (body axes when the DVL is mounted aligned);
an invalid ping has bt_status != 0 and/or the -32.768 m/s sentinel in vx/vy/vz. Altitude 0 means unknown.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navigation.measurements import (AttitudeSamples, DepthSamples, DvlSamples, GpsFixes, ImagePairs,
                                     NavMeasurements, ReadReport, UsblFixes)
from pipeline.atomic import atomic_open
from pipeline.errors import SensorDataError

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
        local_frame: a `pipeline.geo.LocalFrame`; when given, GPS_FIX lines also carry lat:/lon:.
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
        from pipeline.formats.acfr_images import parse_acfr_image_name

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
