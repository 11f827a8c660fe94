"""Navigation sensors sampled from the true motion, with the Sirius filter's noise figures (Williams et al. 2010).

Every stream starts at the dive's first stamp and runs at a fixed rate, so the streams share stamps where their
rates divide (DVL 5 Hz stamps are attitude 10 Hz stamps). What each sensor measures:
  DVL: velocity of the DVL head over the seafloor, in body axes, times (1 + scale error), plus white noise;
       altitude of the DVL above the seafloor below it; invalid (no bottom lock) above 40 m altitude or in dropouts.
  depth: depth of the pressure sensor (its lever arm rotated by the attitude), plus white noise.
  attitude: roll and pitch plus white noise; heading plus white noise plus the compass deviation
       dev(h, t) = a(t) sin h + b(t) cos h + c(t) sin 2h + d(t) cos 2h + e(t)  (hard iron, soft iron, bias), whose
       coefficients drift slowly, so dead reckoning drifts differently on each line direction; plus an optional
       constant misalignment (`compass_bias_deg`) that does not drift.
  USBL: the ship (at the surface, drifting around the vehicle) measures slant range and bearing to the transponder,
       with noise along the line of sight and in bearing; a fraction of fixes are gross outliers.
  GPS: fixes of the body origin's north/east while the vehicle is at the surface.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.measurements import AttitudeSamples, DepthSamples, DvlSamples, GpsFixes, NavMeasurements, UsblFixes
from simulation.config import NoiseConfig
from simulation.terrain import Terrain
from simulation.vehicle import VehicleMotion

DVL_MAX_ALTITUDE_M = 40.0


@dataclass
class SensorErrors:
    """The realised errors, for tests and for explaining drift (not available on a real dive)."""

    compass_deviation_rad: np.ndarray  # (N,) at the attitude stamps
    dvl_scale_error: float
    usbl_outlier: np.ndarray  # (M,) bool per USBL fix
    dvl_dropout: np.ndarray  # (K,) bool per DVL ping
    deviation_coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # (N, 5) a b c d e

    def deviation_model(self) -> str:
        return "dev(h, t) = a(t) sin h + b(t) cos h + c(t) sin 2h + d(t) cos 2h + e(t)"


def compass_deviation(heading_rad: np.ndarray, stamp_s: np.ndarray, cfg: NoiseConfig, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Heading-dependent deviation (rad) at (heading, time) and its coefficients (N, 5)."""
    A = np.deg2rad(cfg.compass_deviation_deg)
    t = stamp_s - stamp_s[0]
    hard = 0.85 * A * np.exp(1j * rng.uniform(0, 2 * np.pi))
    soft = 0.35 * A * np.exp(1j * rng.uniform(0, 2 * np.pi))
    bias = 0.25 * A * rng.choice([-1.0, 1.0])
    coeffs = np.empty((len(t), 5))
    base = [hard.real, hard.imag, soft.real, soft.imag, bias]
    T = max(cfg.compass_deviation_drift_s, 1.0)
    for i, b in enumerate(base):
        # Smooth drift: a sum of two slow sinusoids, about half the coefficient's size.
        p = rng.uniform(0, 2 * np.pi, 2)
        f = rng.uniform(0.7, 1.3, 2) / T
        drift = 0.35 * np.sin(2 * np.pi * f[0] * t + p[0]) + 0.2 * np.sin(2 * np.pi * f[1] * t + p[1])
        coeffs[:, i] = b * (1.0 + drift) + 0.15 * A * drift * (1 if i < 4 else 0)
    coeffs[:, 4] += np.deg2rad(cfg.compass_bias_deg)  # after the drift: a misalignment does not wander
    h = heading_rad
    dev = (coeffs[:, 0] * np.sin(h) + coeffs[:, 1] * np.cos(h) + coeffs[:, 2] * np.sin(2 * h)
           + coeffs[:, 3] * np.cos(2 * h) + coeffs[:, 4])
    return dev, coeffs


def sample_sensors(motion: VehicleMotion, terrain: Terrain, body_T: dict[str, np.ndarray], cfg: NoiseConfig,
                   rng: np.random.Generator) -> tuple[NavMeasurements, SensorErrors]:
    """All navigation streams (images are added by the caller)."""
    on = cfg.enabled
    t0, t1 = float(motion.stamp_s[0]), float(motion.stamp_s[-1])

    def stamps(rate_hz: float) -> np.ndarray:
        return t0 + np.arange(int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1) / rate_hz

    # DVL.
    td = stamps(cfg.dvl_rate_hz)
    R = motion.rotation(td)
    r_dvl = body_T["dvl"][:3, 3]
    v_world = motion.velocity_world(td) + motion.rotation_rate(td) @ r_dvl
    v_body = np.einsum("nji,nj->ni", R, v_world)  # R^T v
    scale = cfg.dvl_scale_error if on else 0.0
    v_meas = v_body * (1.0 + scale)
    if on:
        v_meas = v_meas + rng.normal(0, cfg.dvl_sigma_mps, v_meas.shape)
    dvl_pos = motion.position(td) + R @ r_dvl
    altitude = terrain.depth_at(dvl_pos[:, 0], dvl_pos[:, 1]) - dvl_pos[:, 2]
    if on:
        altitude = altitude + rng.normal(0, 0.01, len(td))
    valid = altitude < DVL_MAX_ALTITUDE_M
    dropout = np.zeros(len(td), bool)
    if on and cfg.dvl_dropouts_per_hour > 0:
        bottom_h = valid.sum() / cfg.dvl_rate_hz / 3600.0
        for _ in range(rng.poisson(cfg.dvl_dropouts_per_hour * bottom_h)):
            start = rng.uniform(t0, t1)
            dropout |= (td >= start) & (td < start + rng.exponential(cfg.dvl_dropout_mean_s))
    valid &= ~dropout
    altitude = np.where(valid, altitude, np.nan)
    dvl = DvlSamples(td, v_meas, altitude, valid)

    # Depth.
    tz = stamps(cfg.depth_rate_hz)
    depth = (motion.position(tz) + motion.rotation(tz) @ body_T["depth"][:3, 3])[:, 2]
    if on:
        depth = depth + rng.normal(0, cfg.depth_sigma_m, len(tz))
    depth_s = DepthSamples(tz, depth)

    # Attitude (the attitude sensor is aligned with the body; its lever arm does not matter for angles).
    ta = stamps(cfg.attitude_rate_hz)
    rpy = motion.rpy(ta)
    if on:
        dev, coeffs = compass_deviation(rpy[:, 2], ta, cfg, rng)
        roll = rpy[:, 0] + rng.normal(0, np.deg2rad(cfg.roll_pitch_sigma_deg), len(ta))
        pitch = rpy[:, 1] + rng.normal(0, np.deg2rad(cfg.roll_pitch_sigma_deg), len(ta))
        head = rpy[:, 2] + dev + rng.normal(0, np.deg2rad(cfg.heading_sigma_deg), len(ta))
    else:
        dev, coeffs = np.zeros(len(ta)), np.zeros((len(ta), 5))
        roll, pitch, head = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    att = AttitudeSamples(ta, roll, pitch, np.mod(head, 2 * np.pi), source="PHINS_COMPASS")

    # USBL from a ship drifting around the vehicle.
    tu = stamps(1.0 / cfg.usbl_interval_s)
    pos_u = motion.position(tu)
    tr = pos_u + motion.rotation(tu) @ body_T["usbl"][:3, 3]
    keep = pos_u[:, 2] > 2.0
    tu, tr = tu[keep], tr[keep]
    tt = tu - t0
    phase = 2 * np.pi * tt / 1500.0 + rng.uniform(0, 2 * np.pi)
    radius = cfg.ship_standoff_m * (1.0 + 0.4 * np.sin(2 * np.pi * tt / 900.0 + rng.uniform(0, 2 * np.pi)))
    ship = tr[:, :2] + radius[:, None] * np.column_stack([np.cos(phase), np.sin(phase)])
    d = tr - np.column_stack([ship, np.zeros(len(tu))])
    sr = np.linalg.norm(d, axis=1)
    bearing = np.arctan2(d[:, 1], d[:, 0])
    elev = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
    outlier = np.zeros(len(tu), bool)
    if on:
        sr = sr + rng.normal(0, cfg.usbl_range_sigma_m, len(tu))
        bearing = bearing + rng.normal(0, np.deg2rad(cfg.usbl_bearing_sigma_deg), len(tu))
        outlier = rng.random(len(tu)) < cfg.usbl_outlier_fraction
    hr = sr * np.cos(elev)
    meas = np.column_stack([ship[:, 0] + hr * np.cos(bearing), ship[:, 1] + hr * np.sin(bearing), sr * np.sin(elev)])
    if outlier.any():
        k = int(outlier.sum())
        ang = rng.uniform(0, 2 * np.pi, k)
        mag = cfg.usbl_outlier_m * rng.uniform(0.5, 1.5, k)
        meas[outlier, 0] += mag * np.cos(ang)
        meas[outlier, 1] += mag * np.sin(ang)
        meas[outlier, 2] += rng.normal(0, 0.2 * cfg.usbl_outlier_m, k)
    d_meas = meas - np.column_stack([ship, np.zeros(len(tu))])
    usbl = UsblFixes(tu, meas, ship, np.linalg.norm(d_meas, axis=1), np.mod(np.arctan2(d_meas[:, 1], d_meas[:, 0]),
                                                                             2 * np.pi))

    # GPS at the surface.
    tg = stamps(cfg.gps_rate_hz)
    pg = motion.position(tg)
    at_surface = pg[:, 2] < 0.2
    gps = None
    if at_surface.any():
        ne = pg[at_surface, :2]
        if on:
            ne = ne + rng.normal(0, cfg.gps_sigma_m, ne.shape)
        gps = GpsFixes(tg[at_surface], ne)

    nav = NavMeasurements(dvl=dvl, depth=depth_s, attitude=att, usbl=usbl if len(tu) else None, gps=gps)
    return nav, SensorErrors(dev, scale, outlier, dropout, coeffs)
