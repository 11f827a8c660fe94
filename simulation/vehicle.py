"""The vehicle's true motion: fly a survey plan at constant speed, holding altitude with a lag, with small roll/pitch.

Timeline (descend=True): surface (GPS) -> vertical descent to altitude -> hover `lead_in_s` -> the plan's path at
`speed_mps` (smooth 2 s speed ramps) -> hover -> vertical ascent -> surface. With descend=False the dive starts and
ends at altitude over the first/last waypoint (short test dives).

The motion is built on a regular grid at `rate_hz` and interpolated with cubic splines, so every sensor can sample
it at its own times and the velocities are the exact derivatives of the positions (noise-free dead reckoning then
reproduces the truth to integration error only).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from core.frames import rpy_to_matrix_batch
from simulation.config import SurveyConfig, VehicleConfig
from simulation.survey import SurveyPlan
from simulation.terrain import Terrain

logger = logging.getLogger(__name__)

RAMP_S = 2.0  # speed ramp at the start and end of the path


@dataclass
class VehicleMotion:
    """True body motion; world = local NED, body = x fwd, y stbd, z down; heading is unwrapped (continuous)."""

    stamp_s: np.ndarray  # (N,) regular grid
    position_ned_m: np.ndarray  # (N, 3) body origin
    rpy_rad: np.ndarray  # (N, 3) roll, pitch, heading (unwrapped)
    imaging_window_s: tuple[float, float]  # stereo pairs are taken in [start, end]
    survey_window_s: tuple[float, float]  # time on the plan's path
    altitude_cam_m: np.ndarray  # (N,) height of the left camera above the seafloor straight below it

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline

        self._pos = CubicSpline(self.stamp_s, self.position_ned_m, axis=0)
        self._rpy = CubicSpline(self.stamp_s, self.rpy_rad, axis=0)

    def position(self, t: np.ndarray) -> np.ndarray:
        return self._pos(np.asarray(t, dtype=float))

    def velocity_world(self, t: np.ndarray) -> np.ndarray:
        return self._pos(np.asarray(t, dtype=float), 1)

    def rpy(self, t: np.ndarray) -> np.ndarray:
        return self._rpy(np.asarray(t, dtype=float))

    def rotation(self, t: np.ndarray) -> np.ndarray:
        a = self.rpy(np.atleast_1d(t))
        return rpy_to_matrix_batch(a[:, 0], a[:, 1], a[:, 2])

    def rotation_rate(self, t: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """(N, 3, 3) dR/dt of world_R_body (central difference of the spline; error ~1e-9)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return (self.rotation(t + h) - self.rotation(t - h)) / (2 * h)

    def pose(self, t: np.ndarray) -> np.ndarray:
        """(N, 4, 4) world_T_body at times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = self.rotation(t)
        T[:, :3, 3] = self.position(t)
        return T


def fly(plan: SurveyPlan, terrain: Terrain, cfg: VehicleConfig, survey: SurveyConfig, body_T_cam: np.ndarray,
        start_stamp_s: float, rng: np.random.Generator) -> VehicleMotion:
    """Fly the plan over the terrain; returns the true motion of the body frame."""
    dt = 1.0 / cfg.rate_hz
    path = plan.path()
    cam_dz = float(body_T_cam[2, 3])
    cam_dx = float(body_T_cam[0, 3])
    p0, h0 = path.sample(np.array([0.0]))
    p1, h1 = path.sample(np.array([path.length_m]))
    seabed0 = float(terrain.depth_at(p0[0, 0], p0[0, 1]))
    z_bottom0 = seabed0 - survey.altitude_m - cam_dz
    t_desc = (z_bottom0 / cfg.vertical_speed_mps + 4 * cfg.altitude_tau_s) if cfg.descend else 0.0
    t_surf = cfg.surface_time_s if cfg.descend else 0.0
    t_move0 = t_surf + t_desc + cfg.lead_in_s
    t_move = path.length_m / cfg.speed_mps + RAMP_S
    t_move1 = t_move0 + t_move
    seabed1 = float(terrain.depth_at(p1[0, 0], p1[0, 1]))
    t_asc = ((seabed1 + 1.0) / cfg.vertical_speed_mps + 4 * cfg.altitude_tau_s) if cfg.descend else 0.0
    t_total = t_move1 + cfg.lead_in_s + t_asc + t_surf
    t = np.arange(0.0, t_total + dt / 2, dt)
    n = len(t)

    # Along-path distance with smooth speed ramps.
    ramp = np.clip((t - t_move0) / RAMP_S, 0, 1)
    ramp = ramp * ramp * (3 - 2 * ramp)
    ramp_out = np.clip((t_move1 - t) / RAMP_S, 0, 1)
    ramp_out = ramp_out * ramp_out * (3 - 2 * ramp_out)
    speed = cfg.speed_mps * np.minimum(ramp, ramp_out)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)])
    s = np.clip(s * (path.length_m / max(s[-1], 1e-9)), 0.0, path.length_m)
    ne, head_path = path.sample(s)
    head_path = np.unwrap(head_path)
    # A real vehicle cannot jump from straight to turning: smooth the curvature steps at the arc ends (~1 s).
    from scipy.ndimage import gaussian_filter1d

    ne = gaussian_filter1d(ne, sigma=0.8 / dt, axis=0, mode="nearest")
    vel = np.gradient(ne, dt, axis=0)
    moving = np.hypot(vel[:, 0], vel[:, 1]) > 0.05 * cfg.speed_mps
    head_smooth = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    # Heading command: the smoothed path's direction while moving (kept on the same 2 pi branch as the path's).
    head_smooth += np.round((head_path - head_smooth) / (2 * np.pi)) * 2 * np.pi
    head_path = np.unwrap(np.where(moving, head_smooth, head_path))

    # Heading: first-order lag behind the path direction plus a slow wobble (crab).
    head = _lag(head_path, dt, cfg.heading_tau_s)
    ph = rng.uniform(0, 2 * np.pi, 6)
    wob = np.deg2rad(cfg.heading_wobble_deg)
    head = head + wob * (0.8 * np.sin(2 * np.pi * t / 17.0 + ph[0]) + 0.4 * np.sin(2 * np.pi * t / 7.3 + ph[1]))

    # Depth reference: hold altitude under the camera, looking a few seconds ahead for rising seafloor.
    cam_ne = ne + cam_dx * np.column_stack([np.cos(head), np.sin(head)])
    seabed = terrain.depth_at(cam_ne[:, 0], cam_ne[:, 1])
    look = max(1, int(round(3.0 / dt)))
    from scipy.ndimage import minimum_filter1d

    seabed_ahead = minimum_filter1d(seabed, size=2 * look + 1, origin=-look, mode="nearest")
    z_ref = seabed_ahead - survey.altitude_m - cam_dz
    if cfg.descend:
        z_ref = np.where((t < t_surf) | (t > t_move1 + cfg.lead_in_s), 0.0, z_ref)
    z = np.empty(n)
    z[0] = 0.0 if cfg.descend else z_ref[0]
    vmax_dt = cfg.vertical_speed_mps * dt
    k_lag = dt / cfg.altitude_tau_s
    zr = z_ref.tolist()
    zk = float(z[0])
    out = [zk]
    for k in range(1, n):  # rate-limited first-order lag (a scalar loop: each step depends on the last)
        step = (zr[k] - zk) * k_lag
        zk += vmax_dt if step > vmax_dt else (-vmax_dt if step < -vmax_dt else step)
        out.append(zk)
    z = np.maximum(np.asarray(out), 0.0)
    z = _lag(z, dt, 0.5)  # smooth the rate limiter's corners

    # Small roll and pitch, plus pitch for climbing and roll into turns.
    ar, ap = np.deg2rad(cfg.roll_amplitude_deg), np.deg2rad(cfg.pitch_amplitude_deg)
    turn_rate = np.gradient(head, dt)
    vz = np.gradient(z, dt)
    roll = ar * (0.75 * np.sin(2 * np.pi * t / 9.1 + ph[2]) + 0.35 * np.sin(2 * np.pi * t / 4.3 + ph[3])) \
        + 0.05 * turn_rate * speed
    pitch = ap * (0.75 * np.sin(2 * np.pi * t / 11.7 + ph[4]) + 0.35 * np.sin(2 * np.pi * t / 5.1 + ph[5])) \
        - np.clip(0.3 * np.arctan2(vz, np.maximum(speed, 0.3)), -np.deg2rad(6), np.deg2rad(6))
    roll = roll * (1.0 + _lag((z < 0.05).astype(float), dt, 3.0))  # waves rock it more at the surface
    roll, pitch = _lag(roll, dt, 0.5), _lag(pitch, dt, 0.5)

    pos = np.column_stack([ne, z])
    rpy = np.column_stack([roll, pitch, head])
    R = rpy_to_matrix_batch(roll, pitch, head)
    cam = pos + R @ body_T_cam[:3, 3]
    alt_cam = terrain.depth_at(cam[:, 0], cam[:, 1]) - cam[:, 2]
    on_path = (t >= t_move0) & (t <= t_move1)
    if on_path.any() and alt_cam[on_path].min() < 0.6:
        logger.warning("vehicle: camera altitude drops to %.2f m over the terrain (raise altitude or lower mounds)",
                       alt_cam[on_path].min())
    img0 = t_move0 - cfg.lead_in_s
    return VehicleMotion(start_stamp_s + t, pos, rpy, (start_stamp_s + img0, start_stamp_s + t_move1),
                         (start_stamp_s + t_move0, start_stamp_s + t_move1), alt_cam)


def _lag(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """First-order low-pass (exponential lag) starting at x[0]."""
    from scipy.signal import lfilter

    if tau <= 0:
        return x.copy()
    a = dt / (tau + dt)
    y, _ = lfilter([a], [1.0, -(1.0 - a)], x, zi=[(1.0 - a) * x[0]])
    return y
