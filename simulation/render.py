"""Stereo rendering of the textured terrain by ray casting (Open3D RaycastingScene), with underwater image formation.

Each pixel centre of each camera is turned into a ray through the lens model of the calibration (cv2.undistortPoints
refined to 1e-12, so the image is rendered in *distorted* pixel coordinates), cast against the terrain mesh, and
shaded:
    radiance = albedo * sum_strobes[ cos(incidence) / d^2 * exp(-c d) * beam(angle) ] * exp(-c r) + backscatter
per channel (c = attenuation_per_m), with the two strobes `strobe_offset_m` fore and aft of the camera along the
body x axis, then vignetting, a fixed gain, shot and read noise, 12-bit quantisation, the left camera's Bayer RGGB
mosaic and the right camera's grey response. `ideal=True` skips all of that: the pixel is the texture albedo at the
ray's hit point (left RGB, right luminance 0.25 R + 0.5 G + 0.25 B), for truth tests.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from simulation.config import RenderConfig
from simulation.terrain import Terrain
from core.camera import StereoCalibration

logger = logging.getLogger(__name__)

LUMA = np.array([0.25, 0.5, 0.25], np.float32)
"""Spectral weights of the grey right camera over the R, G, B channels."""


@dataclass
class RenderedPair:
    """One stereo pair. The uint16 images are what the dive's TIFFs hold (12-bit values << 4)."""

    left_bayer16: np.ndarray  # (H, W) uint16, RGGB mosaic
    right16: np.ndarray  # (H, W) uint16 grey
    left_rgb: np.ndarray  # (H, W, 3) float32 linear radiance in [0, 1] before mosaicking and noise
    right_grey: np.ndarray  # (H, W) float32 linear, before noise
    hits_left: np.ndarray | None = None  # (H, W, 3) float64 world NED hit points of the pixel rays (return_hits)
    hits_right: np.ndarray | None = None


def distort_normalised(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's radial-tangential model on normalised coordinates (N, 2)."""
    k1, k2, p1, p2, k3 = (list(dist) + [0.0] * 5)[:5]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([xd, yd])


def pixel_rays(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H*W, 3) unit ray directions in the camera frame through each pixel centre (row-major), lens model inverted."""
    import cv2

    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.column_stack([u.ravel(), v.ravel()])
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    # Refine to machine precision (cv2's default iteration count leaves ~1e-3 px at the corners).
    target = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]])
    target[:, 0] -= K[0, 1] * target[:, 1] / K[0, 0]
    for _ in range(20):
        err = distort_normalised(xy, dist) - target
        xy = xy - err
        if np.abs(err).max() < 1e-13:
            break
    d = np.column_stack([xy, np.ones(len(xy))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class Renderer:
    """Holds the ray-casting scene of a terrain and the pixel rays of a stereo camera; renders pairs at poses."""

    def __init__(self, terrain: Terrain, calib: StereoCalibration, cfg: RenderConfig, altitude_m: float = 2.0,
                 bits: int = 12, seed: int = 0) -> None:
        import open3d as o3d

        self.terrain = terrain
        self.calib = calib
        self.cfg = cfg
        self.bits = bits
        self.seed = seed
        vertices, faces = terrain.mesh()
        self.offset = vertices.mean(axis=0)  # cast in float32 about the terrain centre (mm precision is not enough)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((vertices - self.offset).astype(np.float32)),
                                 o3d.core.Tensor(faces.astype(np.uint32)))
        self.rays_left = pixel_rays(calib.K_left, calib.dist_left, calib.image_size)
        self.rays_right = pixel_rays(calib.K_right, calib.dist_right, calib.image_size_right or calib.image_size)
        self.rays_left32 = np.ascontiguousarray(self.rays_left.T, dtype=np.float32)  # (3, N)
        self.rays_right32 = np.ascontiguousarray(self.rays_right.T, dtype=np.float32)
        self.gsd_m = altitude_m / calib.K_left[0, 0]
        self.vignette = {side: self._vignette(K, calib.image_size) for side, K in
                         (("left", calib.K_left), ("right", calib.K_right))}
        self.gain = self._gain(altitude_m)

    def _vignette(self, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        w, h = size
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        rho2 = ((u - K[0, 2]) ** 2 + (v - K[1, 2]) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        return (1.0 - self.cfg.vignetting * rho2 * (0.6 + 0.4 * rho2)).astype(np.float32).ravel()

    def _gain(self, altitude_m: float) -> float:
        """Fixed gain so a 0.5-albedo flat floor at the survey altitude reads `exposure` in green at the centre."""
        c = self.cfg.attenuation_per_m[1]
        d = np.hypot(altitude_m, self.cfg.strobe_offset_m)
        cos_i = altitude_m / d
        e = 2 * cos_i / d**2 * np.exp(-c * d) * cos_i
        return float(self.cfg.exposure / (0.5 * e * np.exp(-c * altitude_m)))

    def _cast(self, world_T_cam: np.ndarray, rays_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                        np.ndarray]:
        """Cast the camera's rays; returns hit points relative to self.offset (float32), t, normals, directions."""
        import open3d as o3d

        R = world_T_cam[:3, :3].astype(np.float32)
        c = (world_T_cam[:3, 3] - self.offset).astype(np.float32)
        rays = np.empty((rays_cam.shape[1], 6), np.float32)
        rays[:, :3] = c
        d = rays[:, 3:]
        d[:] = np.dot(R, rays_cam).T  # (3,3) @ (3,N): numpy's (N,3) @ (3,3) float32 is far slower
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        normals = ans["primitive_normals"].numpy()
        hit = c + t[:, None] * d
        return hit, t, normals, np.ascontiguousarray(d)

    def render_view(self, world_T_cam: np.ndarray, side: str, world_R_body: np.ndarray, ideal: bool | None = None,
                    return_hits: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Linear RGB radiance (H*W, 3) float32 of one camera before noise; and the world hit points (float64)."""
        ideal = self.cfg.ideal if ideal is None else ideal
        rays = self.rays_left32 if side == "left" else self.rays_right32
        hit, t, normals, d = self._cast(world_T_cam, rays)
        miss = ~np.isfinite(t)
        hits64 = None
        if return_hits:
            rays64 = self.rays_left if side == "left" else self.rays_right
            hits64 = world_T_cam[:3, 3] + t.astype(np.float64)[:, None] * (rays64 @ world_T_cam[:3, :3].T)
        hn = np.where(miss, 0.0, hit[:, 0].astype(np.float64) + self.offset[0])
        he = np.where(miss, 0.0, hit[:, 1].astype(np.float64) + self.offset[1])
        albedo = self.terrain.albedo(hn, he, self.gsd_m, self.cfg.min_wavelength_px)
        if ideal:
            albedo[miss] = 0.0
            return albedo, hits64
        if miss.any():
            t = np.where(miss, np.float32(100.0), t)
            hit[miss] = 0.0
            albedo[miss] = 0.0
        # Lighting varies slowly across the image (strobe cones, range, vignetting; normals per 3 cm triangle):
        # shade every second pixel each way and interpolate, a quarter of the work.
        w, h = self.calib.image_size if side == "left" else (self.calib.image_size_right or self.calib.image_size)
        sub = np.arange(h * w).reshape(h, w)[::2, ::2]
        gain, offset = self._lighting(world_T_cam, side, world_R_body, hit[sub.ravel()], t[sub.ravel()],
                                      normals[sub.ravel()], d[sub.ravel()])
        import cv2

        hh, ww = sub.shape
        # Sample k of the half grid sits on full pixel 2k: map full pixel x to half-grid coordinate x / 2.
        mx, my = np.meshgrid(np.arange(w, dtype=np.float32) / 2, np.arange(h, dtype=np.float32) / 2)
        gain = cv2.remap(gain.reshape(hh, ww, 3), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        offset = cv2.remap(offset.reshape(hh, ww, 3), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        rad = albedo * gain.reshape(-1, 3)
        rad += offset.reshape(-1, 3)
        return np.clip(rad, 0.0, 1.0), hits64

    def _lighting(self, world_T_cam: np.ndarray, side: str, world_R_body: np.ndarray, hit: np.ndarray,
                  t: np.ndarray, normals: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel: radiance = albedo * gain + offset (strobes, water both ways, backscatter, vignetting)."""
        cfg = self.cfg
        c_rgb = np.asarray(cfg.attenuation_per_m, np.float32)
        # Face the normals towards the camera (the mesh winding is not trusted).
        facing = np.where(np.einsum("ij,ij->i", normals, d) > 0, np.float32(-1.0), np.float32(1.0))
        normals = normals * facing[:, None]
        cam = (world_T_cam[:3, 3] - self.offset).astype(np.float32)
        bx = world_R_body[:, 0].astype(np.float32)
        beam_axis = world_R_body[:, 2].astype(np.float32)  # strobes point down the body z axis
        irr = np.zeros((len(hit), 3), np.float32)
        for sgn in (1.0, -1.0):
            L = (cam + np.float32(sgn * cfg.strobe_offset_m) * bx) - hit  # point -> strobe
            d2 = np.einsum("ij,ij->i", L, L)
            # Incidence cosine (n.L)/|L| times the strobe's cosine beam (-L.axis)/|L|, over |L|^2.
            g = np.clip(np.einsum("ij,ij->i", normals, L), 0.0, None) * np.clip(-(L @ beam_axis), 0.0, None)
            g /= d2 * d2
            dist = np.sqrt(d2)
            for ch in range(3):
                irr[:, ch] += g * np.exp(-c_rgb[ch] * dist)
        water = np.exp(-t[:, None] * c_rgb)  # t is the range: the rays are unit vectors
        w, h = self.calib.image_size if side == "left" else (self.calib.image_size_right or self.calib.image_size)
        vig = self.vignette[side].reshape(h, w)[::2, ::2].ravel()[:, None]
        gain = irr * water * (vig * np.float32(self.gain))
        offset = np.asarray(cfg.backscatter, np.float32) * (np.float32(1.0) - water) * vig
        return gain, offset

    def render(self, world_T_cam_left: np.ndarray, world_R_body: np.ndarray, index: int = 0,
               return_hits: bool = False, ideal: bool | None = None) -> RenderedPair:
        ideal = self.cfg.ideal if ideal is None else ideal
        w, h = self.calib.image_size
        wr, hr = self.calib.image_size_right or self.calib.image_size
        world_T_cam_right = world_T_cam_left @ np.linalg.inv(self.calib.right_T_left)
        left, hits_l = self.render_view(world_T_cam_left, "left", world_R_body, ideal, return_hits)
        right_rgb, hits_r = self.render_view(world_T_cam_right, "right", world_R_body, ideal, return_hits)
        left = left.reshape(h, w, 3)
        right = (right_rgb[:, 0] * LUMA[0] + right_rgb[:, 1] * LUMA[1] + right_rgb[:, 2] * LUMA[2]).reshape(hr, wr)
        full = (1 << self.bits) - 1
        mosaic = bayer_rggb(left)
        if ideal:
            left_dn = np.round(mosaic * full)
            right_dn = np.round(right * full)
        else:
            rng = np.random.default_rng([self.seed, 99, index])
            left_dn = self._sensor(mosaic, rng)
            right_dn = self._sensor(right, rng)
        shift = 16 - self.bits
        to16 = lambda a: (np.clip(a, 0, full).astype(np.uint16) << shift).astype(np.uint16)  # noqa: E731
        return RenderedPair(to16(left_dn), to16(right_dn), left, right,
                            hits_l.reshape(h, w, 3) if hits_l is not None else None,
                            hits_r.reshape(hr, wr, 3) if hits_r is not None else None)

    def _sensor(self, signal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        full = (1 << self.bits) - 1
        electrons = signal * self.cfg.full_well_e
        noisy = electrons + np.sqrt(np.maximum(electrons, 0.0)) * rng.standard_normal(signal.shape)
        dn = noisy / self.cfg.full_well_e * full + self.cfg.read_noise_dn * rng.standard_normal(signal.shape)
        return np.round(dn)


def bayer_rggb(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) -> (H, W) RGGB mosaic: R at even row/even column, B at odd/odd, G elsewhere."""
    h, w, _ = rgb.shape
    out = np.empty((h, w), rgb.dtype)
    out[0::2, 0::2] = rgb[0::2, 0::2, 0]
    out[0::2, 1::2] = rgb[0::2, 1::2, 1]
    out[1::2, 0::2] = rgb[1::2, 0::2, 1]
    out[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return out


def demosaic_rggb(mosaic: np.ndarray) -> np.ndarray:
    """RGGB mosaic -> BGR image with OpenCV (its Bayer codes name the pattern from the second row: RGGB = BayerBG)."""
    import cv2

    return cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2BGR)


def make_renderer(sim, ideal: bool | None = None) -> Renderer:
    """A Renderer for a SimulatedNav (its terrain, calibration, render config and survey altitude)."""
    from dataclasses import replace

    cfg = sim.config.render if ideal is None else replace(sim.config.render, ideal=ideal)
    return Renderer(sim.terrain, sim.calibration, cfg, sim.config.survey.altitude_m, sim.config.camera.bits,
                    sim.seed)


def render_pair(sim, index: int, renderer: Renderer | None = None, return_hits: bool = False,
                ideal: bool | None = None) -> RenderedPair:
    """Render stereo pair `index` of a SimulatedNav at its true pose (build a Renderer once for many pairs)."""
    r = renderer or make_renderer(sim, ideal)
    T = sim.truth_cam.world_T_x[index]
    R_body = sim.motion.rotation(np.array([sim.truth_cam.stamp_s[index]]))[0]
    return r.render(T, R_body, index, return_hits, ideal)
