"""A small synthetic survey with known truth, for meshing tests and benchmarks (independent of `simulation/`).

A smooth heightfield seafloor with coral-head bumps (local NED, z down), textured by a multi-scale noise image in
north/east, seen by a down-looking stereo camera on lawnmower lines. Images are rendered by ray casting the terrain
(open3d RaycastingScene) and sampling the texture; each view gets its own gain and vignetting so that blending has
lighting differences to hide. Per-pair stereo points are ray-cast at feature-like pixels, with depth noise of the
stereo geometry, as the stereo stage would write them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshing.raycast import make_scene, raycast_pixels
from core.frames import BODY_R_CAM_DOWN, make_pose, rot_z
from core.camera import StereoCalibration


@dataclass(frozen=True)
class SyntheticSpec:
    north_m: float = 4.0
    """Survey extent north of the origin (lines run north)."""
    east_m: float = 3.0
    """Survey extent east."""
    seabed_depth_m: float = 20.0
    """Mean seafloor depth (NED z)."""
    altitude_m: float = 2.0
    """Camera height above the mean seafloor."""
    line_spacing_m: float = 0.8
    """Distance between survey lines."""
    along_spacing_m: float = 0.4
    """Distance between images along a line."""
    image_size: tuple[int, int] = (1360, 1024)
    """Full image size (w, h)."""
    focal_px: float = 1770.0
    """Focal length at full size (about 42 x 32 deg field of view)."""
    baseline_m: float = 0.12
    """Stereo baseline (right camera at +x of the left one)."""
    points_per_pair: int = 3000
    """Sparse stereo points per pair."""
    disparity_noise_px: float = 0.1
    """Stereo matching noise (full-resolution pixels) turned into depth noise."""
    texture_res_m: float = 0.002
    """Ground sample distance of the true texture."""
    texture_contrast: float = 1.0
    """Scale of the texture's variation about its mean colour (lower: calmer, seams show more)."""
    gain_spread: float = 0.2
    """Per-view brightness gains are uniform in 1 +- this (lighting differences between images)."""
    seed: int = 1


@dataclass
class SyntheticDive:
    spec: SyntheticSpec
    calib: StereoCalibration
    stamp_s: np.ndarray  # (N,)
    world_T_cam: np.ndarray  # (N, 4, 4) left camera
    terrain_vertices: np.ndarray  # (V, 3) world
    terrain_triangles: np.ndarray  # (F, 3)
    texture: np.ndarray  # (H, W, 3) uint8, row 0 = north edge, column 0 = west edge
    texture_origin_ne: tuple[float, float]  # (north, east) of the texture's top-left corner
    gains: np.ndarray  # (N, 3) per-view colour gains
    pairs: list[dict] = field(default_factory=list)  # per pair: the stereo/pairs npz keys

    def height(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        return terrain_height(self.spec, north_m, east_m)

    def texture_at(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """Bilinear true colour (float 0..255) at world north/east."""
        import cv2

        res = self.spec.texture_res_m
        col = ((np.asarray(east_m) - self.texture_origin_ne[1]) / res - 0.5).astype(np.float32)
        row = ((self.texture_origin_ne[0] - np.asarray(north_m)) / res - 0.5).astype(np.float32)
        shape = col.shape
        col, row = np.nan_to_num(col.ravel()), np.nan_to_num(row.ravel())
        n = col.size
        width = 4096
        pad = (-n) % width
        col, row = np.pad(col, (0, pad)).reshape(-1, width), np.pad(row, (0, pad)).reshape(-1, width)
        out = cv2.remap(self.texture, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return out.reshape(-1, 3)[:n].reshape(*shape, 3).astype(np.float32)

    def render_left(self, i: int, scale: float = 1.0) -> np.ndarray:
        """The i-th left image (RGB uint8) at `scale` of full size, with the view's gain and vignetting."""
        return self._render(self.world_T_cam[i], self.calib.scaled(scale) if scale != 1 else self.calib, self.gains[i])

    def render_right(self, i: int, scale: float = 1.0) -> np.ndarray:
        """The i-th right image (grey uint8)."""
        from core.frames import invert_pose

        cal = self.calib.scaled(scale) if scale != 1 else self.calib
        world_T_right = self.world_T_cam[i] @ invert_pose(cal.right_T_left)
        rgb = self._render(world_T_right, cal, self.gains[i], K=cal.K_right)
        return (rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114])).round().astype(np.uint8)

    def _render(self, world_T_cam: np.ndarray, cal: StereoCalibration, gain: np.ndarray,
                K: np.ndarray | None = None) -> np.ndarray:
        w, h = cal.image_size
        K = cal.K_left if K is None else K
        t_hit, hit = raycast_pixels(self.scene, world_T_cam, K, w, h)
        rgb = self.texture_at(hit[..., 0], hit[..., 1])
        u, v = np.meshgrid((np.arange(w) - K[0, 2]) / K[0, 0], (np.arange(h) - K[1, 2]) / K[1, 1])
        vignette = 1.0 / (1.0 + 0.35 * (u * u + v * v) * (K[0, 0] / w) ** 2 * 4)
        rgb = rgb * gain[None, None, :] * vignette[..., None]
        rgb[~np.isfinite(t_hit)] = 0
        return np.clip(rgb, 0, 255).round().astype(np.uint8)

    @property
    def scene(self):
        if getattr(self, "_scene", None) is None:
            self._scene = make_scene(self.terrain_vertices, self.terrain_triangles)
        return self._scene

    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d.pop("_scene", None)
        return d


def terrain_height(spec: SyntheticSpec, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """NED z (m, down) of the true seafloor."""
    x, y = np.asarray(north_m, dtype=float), np.asarray(east_m, dtype=float)
    z = spec.seabed_depth_m + 0.12 * np.sin(2 * np.pi * x / 3.1 + 0.4) * np.cos(2 * np.pi * y / 2.3) \
        + 0.02 * np.sin(2 * np.pi * (x + 0.6 * y) / 0.45)
    rng = np.random.default_rng(spec.seed + 7)
    n_bumps = max(2, int(spec.north_m * spec.east_m / 2))
    cx = rng.uniform(0, spec.north_m, n_bumps)
    cy = rng.uniform(0, spec.east_m, n_bumps)
    hgt = rng.uniform(0.1, 0.3, n_bumps)
    sig = rng.uniform(0.15, 0.3, n_bumps)
    for a, b, hh, s in zip(cx, cy, hgt, sig):
        z = z - hh * np.exp(-((x - a) ** 2 + (y - b) ** 2) / (2 * s * s))  # coral heads rise (z decreases)
    return z


def _noise_texture(h: int, w: int, rng: np.random.Generator, contrast: float = 1.0) -> np.ndarray:
    import cv2

    img = np.zeros((h, w, 3), np.float32)
    for octave, amp in ((4, 50.0), (16, 40.0), (64, 30.0), (256, 25.0)):
        small = rng.normal(0, 1, (max(2, h * octave // 1024), max(2, w * octave // 1024), 3)).astype(np.float32)
        img += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    # Pebbles: small sharp blobs give the feature matcher corners to find
    n = int(h * w / 400)
    ys, xs = rng.integers(0, h, n), rng.integers(0, w, n)
    cols = rng.uniform(-70, 70, (n, 3))
    for y0, x0, c in zip(ys, xs, cols):
        cv2.circle(img, (int(x0), int(y0)), int(rng.integers(2, 6)), tuple(float(v) for v in c), -1)
    base = np.array([120.0, 130.0, 100.0], np.float32)
    return np.clip(img * contrast + base, 0, 255).astype(np.uint8)


def make_synthetic_dive(spec: SyntheticSpec = SyntheticSpec()) -> SyntheticDive:
    """Terrain, texture, camera poses and per-pair stereo points (no images: render them on demand)."""
    rng = np.random.default_rng(spec.seed)
    pad = 1.5
    step = 0.02
    xs = np.arange(-pad, spec.north_m + pad + step / 2, step)
    ys = np.arange(-pad, spec.east_m + pad + step / 2, step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = terrain_height(spec, X, Y)
    verts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    nx, ny = X.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])

    tex_h = int(round((spec.north_m + 2 * pad) / spec.texture_res_m))
    tex_w = int(round((spec.east_m + 2 * pad) / spec.texture_res_m))
    texture = _noise_texture(tex_h, tex_w, rng, spec.texture_contrast)
    tex_origin = (spec.north_m + pad, -pad)

    w, h = spec.image_size
    K = np.array([[spec.focal_px, 0, (w - 1) / 2], [0, spec.focal_px, (h - 1) / 2], [0, 0, 1]])
    calib = StereoCalibration((w, h), K, np.zeros(5), K.copy(), np.zeros(5), np.eye(3),
                              np.array([-spec.baseline_m, 0.0, 0.0]))

    poses, stamps = [], []
    z_cam = spec.seabed_depth_m - spec.altitude_m
    lines = np.arange(0.0, spec.east_m + 1e-9, spec.line_spacing_m)
    t = 1.7e9
    for k, e in enumerate(lines):
        north = np.arange(0.0, spec.north_m + 1e-9, spec.along_spacing_m)
        heading = 0.0
        if k % 2:
            north, heading = north[::-1], np.pi
        for n in north:
            yaw_jitter, rp = rng.normal(0, 0.03), rng.normal(0, 0.03, 2)
            from core.frames import rot_x, rot_y

            world_R_body = rot_z(heading + yaw_jitter) @ rot_y(rp[1]) @ rot_x(rp[0])
            pos = np.array([n, e, z_cam]) + rng.normal(0, [0.02, 0.02, 0.03])
            poses.append(make_pose(world_R_body @ BODY_R_CAM_DOWN, pos))
            stamps.append(t)
            t += 1.0
    poses = np.asarray(poses)
    g = spec.gain_spread
    gains = rng.uniform(1 - g, 1 + g, (len(poses), 1)) * rng.uniform(0.93, 1.07, (len(poses), 3))

    dive = SyntheticDive(spec, calib, np.asarray(stamps), poses, verts, tris, texture, tex_origin, gains)
    for i in range(len(poses)):
        dive.pairs.append(synthetic_pair_points(dive, i, rng))
    return dive


def synthetic_pair_points(dive: SyntheticDive, i: int, rng: np.random.Generator) -> dict:
    """The stereo engineer's per-pair npz content for pair i: noisy triangulated points at feature-like pixels."""
    spec = dive.spec
    w, h = spec.image_size
    n = spec.points_per_pair
    uv = np.stack([rng.uniform(8, w - 9, n), rng.uniform(8, h - 9, n)], axis=1)
    K = dive.calib.K_left
    t_hit, hit = raycast_pixels(dive.scene, dive.world_T_cam[i], K, w, h, uv=uv)
    ok = np.isfinite(t_hit)
    uv, z = uv[ok], t_hit[ok]
    # Depth noise of a rectified stereo pair: sigma_z = z^2 sigma_d / (f b)
    sigma_z = z * z * spec.disparity_noise_px / (spec.focal_px * spec.baseline_m)
    z_noisy = z + rng.normal(0, 1, len(z)) * sigma_z
    ray = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(z))], 1)
    pts = ray * z_noisy[:, None]
    cov = np.zeros((len(z), 3, 3))
    cov[:, 2, 2] = sigma_z**2
    cov[:, 0, 0] = cov[:, 1, 1] = (z / spec.focal_px * 0.3) ** 2
    return {"points_cam_m": pts, "points_cov_m2": cov, "uv_left_px": uv, "stamp_s": float(dive.stamp_s[i]),
            "descriptors": np.zeros((len(z), 0), np.float32), "feature_scale": 1.0}
