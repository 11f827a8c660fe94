"""Dead reckoning: DVL bottom-track velocity rotated by attitude and integrated, depth from the pressure sensor.

The DR starts (`NavConfig.start_at`) either at the first position fixes (the median offset of up to five of the first
GPS fixes, else USBL fixes, after the lever arms are applied) or at the dive origin (0, 0) in north/east. Depth is
always the pressure depth. The simulator's dives start at the surface at the origin with GPS, so both agree there.

Bad input is handled explicitly and counted in `DeadReckoningResult.report` (never silently dropped): NaN samples,
duplicate and backwards stamps (dropped, after a stable sort), heading wraps through 0/360 (unwrapped before
interpolation), DVL dropouts (gaps longer than `dvl_max_gap_s`, bridged by interpolating the body velocity across the
gap, with inflated uncertainty), USBL fixes with impossible ranges.

Covariance of the horizontal position is propagated in closed form: integrated white DVL noise, white heading noise,
plus the coherent effects of a DVL scale error (`dvl_scale_sigma`) and a constant compass bias
(`heading_bias_sigma_deg`), which dominate over a dive.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from navigation.config import NavConfig
from core.frames import adjoint, invert_pose, rpy_to_matrix_batch
from core.measurements import NavMeasurements
from core.trajectory import Trajectory

logger = logging.getLogger(__name__)


@dataclass
class CleanSeries:
    stamp_s: np.ndarray
    values: np.ndarray  # (N, k)


def clean_series(name: str, stamp_s: np.ndarray, values: np.ndarray, counts: dict[str, int],
                 valid: np.ndarray | None = None) -> CleanSeries:
    """Drop NaN rows, sort by time, drop duplicate stamps; counts go to `counts` under `<name>_<reason>`."""
    stamp_s = np.asarray(stamp_s, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(stamp_s), -1)
    keep = np.isfinite(stamp_s) & np.all(np.isfinite(values), axis=1)
    counts[f"{name}_nan"] = counts.get(f"{name}_nan", 0) + int((~keep).sum())
    if valid is not None:
        inv = keep & ~np.asarray(valid, bool)
        counts[f"{name}_invalid"] = counts.get(f"{name}_invalid", 0) + int(inv.sum())
        keep &= np.asarray(valid, bool)
    t, v = stamp_s[keep], values[keep]
    backwards = int(np.sum(np.diff(t) < 0))
    counts[f"{name}_backwards"] = counts.get(f"{name}_backwards", 0) + backwards
    if backwards:
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    dup = np.concatenate([[False], np.diff(t) <= 0])
    counts[f"{name}_duplicate"] = counts.get(f"{name}_duplicate", 0) + int(dup.sum())
    return CleanSeries(t[~dup], v[~dup])


@dataclass
class AttitudeTrack:
    """Attitude interpolated on demand; heading unwrapped so that 359 -> 1 deg interpolates through north."""

    stamp_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heading_unwrapped_rad: np.ndarray
    world_R_body_fix: np.ndarray  # (3, 3) body_R_attitude^T: removes the sensor's mounting angles

    def rpy(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.interp(t, self.stamp_s, self.roll_rad), np.interp(t, self.stamp_s, self.pitch_rad),
                np.interp(t, self.stamp_s, self.heading_unwrapped_rad))

    def world_R_body(self, t: np.ndarray) -> np.ndarray:
        r, p, h = self.rpy(np.atleast_1d(t))
        return rpy_to_matrix_batch(r, p, h) @ self.world_R_body_fix


def attitude_track(nav: NavMeasurements, body_T_attitude: np.ndarray, counts: dict[str, int]) -> AttitudeTrack:
    a = nav.attitude
    s = clean_series("attitude", a.stamp_s, np.column_stack([a.roll_rad, a.pitch_rad, a.heading_rad]), counts)
    if len(s.stamp_s) < 2:
        raise ValueError(f"attitude: {len(s.stamp_s)} usable samples, need at least 2")
    head = np.unwrap(s.values[:, 2])
    counts["heading_wraps"] = int(np.sum(np.abs(np.diff(np.floor(head / (2 * np.pi)))) > 0))
    gaps = np.diff(s.stamp_s)
    counts["attitude_gaps"] = int(np.sum(gaps > 1.0))
    return AttitudeTrack(s.stamp_s, s.values[:, 0], s.values[:, 1], head, body_T_attitude[:3, :3].T)


def angular_rate_body(att: AttitudeTrack, t: np.ndarray, half_window_s: float = 1.0) -> np.ndarray:
    """Body angular rate (rad/s) from attitude differences over +-half_window_s (smooths compass noise)."""
    from scipy.spatial.transform import Rotation

    Ra = att.world_R_body(t - half_window_s)
    Rb = att.world_R_body(t + half_window_s)
    rel = np.einsum("nji,njk->nik", Ra, Rb)
    return Rotation.from_matrix(rel).as_rotvec() / (2 * half_window_s)


@dataclass
class DvlTrack:
    """DVL body velocity of the vehicle's origin (lever-arm rotation term removed), with dropout bookkeeping."""

    stamp_s: np.ndarray
    velocity_body_mps: np.ndarray
    gaps: list[tuple[float, float]]  # (start, end) of each dropout longer than dvl_max_gap_s

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """Linear across internal gaps; zero before the first and after the last valid sample (e.g. at the surface,
        out of bottom lock: the vehicle is assumed to hold station, with the dropout uncertainty)."""
        return np.column_stack([np.interp(t, self.stamp_s, self.velocity_body_mps[:, k], left=0.0, right=0.0)
                                for k in range(3)])

    def gap_elapsed_s(self, t: np.ndarray) -> np.ndarray:
        """Seconds since the start of the dropout each stamp lies in (0 outside dropouts)."""
        out = np.where(t < self.stamp_s[0], t - t.min(), 0.0)
        out = np.where(t > self.stamp_s[-1], t - self.stamp_s[-1], out)
        for a, b in self.gaps:
            m = (t > a) & (t < b)
            out[m] = t[m] - a
        return out

    def in_gap(self, t: np.ndarray) -> np.ndarray:
        out = (t < self.stamp_s[0]) | (t > self.stamp_s[-1])
        for a, b in self.gaps:
            out |= (t > a) & (t < b)
        return out


def dvl_track(nav: NavMeasurements, body_T_dvl: np.ndarray, att: AttitudeTrack, cfg: NavConfig,
              counts: dict[str, int]) -> DvlTrack:
    d = nav.dvl
    s = clean_series("dvl", d.stamp_s, d.velocity_body_mps, counts, valid=d.valid)
    if len(s.stamp_s) < 2:
        raise ValueError(f"dvl: {len(s.stamp_s)} valid samples, need at least 2")
    v_body_dvl = s.values @ body_T_dvl[:3, :3].T if not np.allclose(body_T_dvl[:3, :3], np.eye(3)) else s.values
    # The DVL sees v + w x r at its mounting point; remove the rotational part.
    w = angular_rate_body(att, s.stamp_s)
    v = v_body_dvl - np.cross(w, body_T_dvl[:3, 3])
    dt = np.diff(s.stamp_s)
    idx = np.flatnonzero(dt > cfg.dvl_max_gap_s)
    gaps = [(float(s.stamp_s[k]), float(s.stamp_s[k + 1])) for k in idx]
    counts["dvl_dropouts"] = len(gaps)
    counts["dvl_longest_gap_s"] = float(dt.max()) if len(dt) else 0.0
    counts["dvl_dropout_total_s"] = float(sum(b - a for a, b in gaps))
    return DvlTrack(s.stamp_s, v, gaps)


@dataclass
class DeadReckoningResult:
    body: Trajectory  # world_T_body on the integration grid (DVL samples + requested stamps), with covariances
    at_images: Trajectory | None  # world_T_body at the image pair stamps
    camera: Trajectory | None  # world_T_cam_left at the image pair stamps
    dvl_position_m: np.ndarray  # (N, 3) DVL-only integrated positions on the body grid (z from vz), for odometry
    white_var_m2: np.ndarray  # (N,) accumulated white-noise variance of DVL integration per axis (dropouts inflated)
    report: dict = field(default_factory=dict)

    def index_of(self, stamp_s: np.ndarray) -> np.ndarray:
        """Grid indices of stamps that were requested (exact match)."""
        idx = np.searchsorted(self.body.stamp_s, stamp_s)
        return np.clip(idx, 0, len(self.body) - 1)


def transform_covariances(cov: np.ndarray, x_T_y: np.ndarray) -> np.ndarray:
    """Covariances of world_T_x (right, Pose3 tangent) -> of world_T_y = world_T_x @ x_T_y."""
    A = adjoint(invert_pose(x_T_y))
    return A @ cov @ A.T


def first_fix_offset(nav: NavMeasurements, body_T_sensors: dict[str, np.ndarray], p_at, R_at, cfg: NavConfig,
                     counts: dict[str, int]) -> tuple[np.ndarray, float, str]:
    """Horizontal offset that puts the DR on the first fixes; returns (offset_ne, sigma_m, source)."""
    if cfg.start_at == "origin":
        return np.zeros(2), 0.0, "origin"
    cand = []
    if nav.gps is not None and len(nav.gps.stamp_s):
        g = clean_series("gps", nav.gps.stamp_s, nav.gps.position_ne_m, counts)
        cand.append(("gps", g.stamp_s[:5], g.values[:5], body_T_sensors.get("gps", np.eye(4))[:3, 3],
                     cfg.gps_sigma_m))
    if nav.usbl is not None and len(nav.usbl.stamp_s):
        u, _ = usable_usbl(nav, cfg, counts={})
        if len(u.stamp_s):
            cand.append(("usbl", u.stamp_s[:5], u.values[:5, :2], body_T_sensors.get("usbl", np.eye(4))[:3, 3],
                         cfg.usbl_sigma_m))
    if not cand:
        return np.zeros(2), 0.0, "origin (no fixes)"
    cand.sort(key=lambda c: c[1][0])  # the earliest stream
    name, t, ne, arm, sigma = cand[0]
    pred = p_at(t)[:, :2] + (R_at(t) @ arm)[:, :2]
    off = np.median(ne - pred, axis=0)
    return off, sigma / np.sqrt(len(t)), name


def usable_usbl(nav: NavMeasurements, cfg: NavConfig, counts: dict[str, int]) -> tuple[CleanSeries, np.ndarray]:
    """USBL fixes after cleaning, rows [n, e, d, ship_n, ship_e, slant_range, bearing]; impossible ranges (beyond
    usbl_max_range_m, or above the surface) are counted and dropped. Also returns the original row index of each."""
    u = nav.usbl
    vals = np.column_stack([u.position_ned_m, u.ship_ne_m, u.slant_range_m, u.bearing_rad]).astype(float)
    idx = np.arange(len(u.stamp_s), dtype=float)
    s = clean_series("usbl", u.stamp_s, np.column_stack([u.position_ned_m, idx]), counts)
    rows = s.values[:, 3].astype(int)
    full = vals[rows]
    horiz = np.hypot(full[:, 0] - np.where(np.isfinite(full[:, 3]), full[:, 3], full[:, 0]),
                     full[:, 1] - np.where(np.isfinite(full[:, 4]), full[:, 4], full[:, 1]))
    rng = np.where(np.isfinite(full[:, 5]), full[:, 5], horiz)
    ok = (rng <= cfg.usbl_max_range_m) & (horiz <= cfg.usbl_max_range_m) & (full[:, 2] > -5.0)
    counts["usbl_impossible_range"] = counts.get("usbl_impossible_range", 0) + int((~ok).sum())
    return CleanSeries(s.stamp_s[ok], full[ok]), rows[ok]


def dead_reckon(nav: NavMeasurements, body_T_sensors: dict[str, np.ndarray], cfg: NavConfig,
                extra_stamps_s: np.ndarray | None = None) -> DeadReckoningResult:
    """Integrate DVL velocity with attitude; z from pressure depth; covariance propagated.

    Args:
        nav: the dive's measurements.
        body_T_sensors: 4x4 lever arms keyed dvl, depth, attitude, usbl, cam_left (identity where missing).
        cfg: the nav config.
        extra_stamps_s: more stamps to put on the grid (e.g. graph nodes); image stamps are always included.
    """
    counts: dict[str, int] = {}
    eye = np.eye(4)
    att = attitude_track(nav, body_T_sensors.get("attitude", eye), counts)
    dvl = dvl_track(nav, body_T_sensors.get("dvl", eye), att, cfg, counts)
    dep = clean_series("depth", nav.depth.stamp_s, nav.depth.depth_m, counts)
    if len(dep.stamp_s) < 1:
        raise ValueError("depth: no usable samples")
    counts["depth_gaps"] = int(np.sum(np.diff(dep.stamp_s) > 5.0))

    t0, t1 = dvl.stamp_s[0], dvl.stamp_s[-1]
    parts = [dvl.stamp_s]
    img_t = None
    if nav.images is not None and len(nav.images):
        img_t = np.asarray(nav.images.stamp_s, dtype=float)
        parts.append(img_t)
        t0, t1 = min(t0, img_t[0]), max(t1, img_t[-1])
    if extra_stamps_s is not None:
        parts.append(np.asarray(extra_stamps_s, dtype=float))
    grid = np.unique(np.concatenate(parts))
    grid = grid[(grid >= t0) & (grid <= t1)]

    R = att.world_R_body(grid)
    v_body = dvl.velocity(grid)
    v_world = np.einsum("nij,nj->ni", R, v_body)
    dt = np.diff(grid)
    steps = 0.5 * (v_world[1:] + v_world[:-1]) * dt[:, None]
    p3 = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])

    # Depth of the body origin from the pressure sensor.
    arm_d = body_T_sensors.get("depth", eye)[:3, 3]
    z = np.interp(grid, dep.stamp_s, dep.values[:, 0]) - (R @ arm_d)[:, 2]
    pos = p3.copy()
    pos[:, 2] = z

    def p_at(t):
        return np.column_stack([np.interp(t, grid, pos[:, k]) for k in range(3)])

    off, sigma0, start_src = first_fix_offset(nav, body_T_sensors, p_at, att.world_R_body, cfg, counts)
    pos[:, :2] += off
    counts["start"] = start_src

    # Covariance: state [theta_world (3), p_world (3)].
    n = len(grid)
    gap = dvl.in_gap(0.5 * (grid[1:] + grid[:-1]))
    # In a dropout the bridged velocity is wrong by a roughly constant amount: the error grows like sigma * tau.
    tau = dvl.gap_elapsed_s(grid[:-1])
    gap_var = cfg.dvl_dropout_sigma_mps ** 2 * ((tau + dt) ** 2 - tau ** 2)
    white_var = cfg.dvl_velocity_sigma_mps ** 2 / cfg.dvl_rate_hz * dt
    white = np.concatenate([[0.0], np.cumsum(np.where(gap, gap_var, white_var))])  # per axis, m^2
    sh = np.deg2rad(cfg.heading_sigma_deg)
    step_len2 = np.sum(steps[:, :2] ** 2, axis=1)
    head_white = np.concatenate([[0.0], np.cumsum(step_len2 * sh ** 2 * 0.1)])  # ~10 attitude samples per metre
    d = pos[:, :2] - pos[0, :2]
    perp = np.column_stack([-d[:, 1], d[:, 0]])  # e_z x d
    sb = np.deg2rad(cfg.heading_bias_sigma_deg)
    cov = np.zeros((n, 6, 6))
    rp = np.deg2rad(cfg.roll_pitch_sigma_deg)
    cov[:, 0, 0] = rp ** 2
    cov[:, 1, 1] = rp ** 2
    cov[:, 2, 2] = sh ** 2 + sb ** 2
    cov[:, 3, 3] = cov[:, 4, 4] = white + 0.5 * head_white + sigma0 ** 2
    cov[:, 3:5, 3:5] += sb ** 2 * np.einsum("ni,nj->nij", perp, perp)
    cov[:, 3:5, 3:5] += cfg.dvl_scale_sigma ** 2 * np.einsum("ni,nj->nij", d, d)
    cov[:, 2, 3:5] = cov[:, 3:5, 2] = sb ** 2 * perp
    cov[:, 5, 5] = cfg.depth_sigma_m ** 2
    # world (theta, p) -> body tangent (R^T theta, R^T p)
    B = np.zeros((n, 6, 6))
    B[:, :3, :3] = np.swapaxes(R, 1, 2)
    B[:, 3:, 3:] = np.swapaxes(R, 1, 2)
    cov = B @ cov @ np.swapaxes(B, 1, 2)

    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = pos
    body = Trajectory(grid, T, cov, meta={"frame": "body", "solution": "dead_reckoning"})
    at_images = camera = None
    if img_t is not None:
        idx = np.searchsorted(grid, img_t)
        at_images = body.subset(idx)
        at_images.ids = np.arange(len(idx))
        cam = body_T_sensors.get("cam_left", eye)
        camera = Trajectory(img_t, at_images.world_T_x @ cam, transform_covariances(at_images.covariance, cam),
                            np.arange(len(idx)), {"frame": "cam_left", "solution": "dead_reckoning"})
    travel = float(np.sum(np.linalg.norm(steps, axis=1)))
    report = {"counts": counts, "n_grid": int(n), "duration_s": float(grid[-1] - grid[0]), "travel_m": travel,
              "start_offset_ne_m": off.tolist(), "final_sigma_ne_m": np.sqrt(np.diag(cov[-1])[3:5]).tolist(),
              "reader": nav.report.to_dict()}
    logger.info("dead_reckoning: %d samples, %.0f m in %.0f s, %d DVL dropouts (longest gap %.1f s)", n, travel,
                report["duration_s"], counts["dvl_dropouts"], counts["dvl_longest_gap_s"])
    return DeadReckoningResult(body, at_images, camera, p3, white, report)
