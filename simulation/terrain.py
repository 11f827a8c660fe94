"""A synthetic seafloor: heightfield, habitat classes and a procedural colour texture, in the dive's local NED frame.

The heightfield is a regular grid (rows go north, columns go east) of seafloor *depth* (positive down, m). Habitat
(sand, rubble, reef, rock) is a soft weight per class per cell; it decides both the relief (reef mounds with rubble
skirts, ripples on sand, flat rock outcrops) and the colour. The texture is procedural: a sum of band-limited noise
octaves from 0.6 m down to a few millimetres, evaluated at any (north, east), so that a 1 mm/pixel image and a 2 cm
orthomosaic come from the same seafloor without storing gigapixels. Octaves shorter than a few pixels of the
image being made are faded out (like mipmapping), which keeps rendering alias-free.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from simulation.config import TerrainConfig

logger = logging.getLogger(__name__)

HABITATS = ("sand", "rubble", "reef", "rock")
"""Habitat class names; habitat.tif stores their index (0..3)."""

# Per class: base colour, alternative colour (mixed in by a low-frequency field), and the contrast of each texture
# octave (OCTAVES_M). Values are linear albedo.
OCTAVES_M = (0.6, 0.24, 0.096, 0.038, 0.0154, 0.0062, 0.0025)
_CLASS_LOOK = {
    "sand": ((0.62, 0.56, 0.42), (0.52, 0.50, 0.40), (0.10, 0.10, 0.12, 0.16, 0.20, 0.22, 0.20)),
    "rubble": ((0.46, 0.42, 0.36), (0.60, 0.58, 0.52), (0.10, 0.18, 0.34, 0.36, 0.26, 0.18, 0.14)),
    "reef": ((0.34, 0.26, 0.22), (0.22, 0.30, 0.20), (0.22, 0.30, 0.34, 0.30, 0.26, 0.20, 0.16)),
    "rock": ((0.36, 0.35, 0.33), (0.28, 0.27, 0.26), (0.16, 0.20, 0.22, 0.22, 0.24, 0.24, 0.20)),
}
_TILE_PX = 1024
_TILE_CYCLES = 16.0  # the noise tiles' dominant spatial frequency, cycles per tile


@dataclass
class Terrain:
    """A heightfield over a north/east grid; cell (i, j) is at north0_m + i cell_m, east0_m + j cell_m."""

    north0_m: float
    east0_m: float
    cell_m: float
    depth_m: np.ndarray  # (ny, nx) float64, seafloor depth, positive down
    habitat_weights: np.ndarray  # (4, ny, nx) float32, soft class weights summing to 1 (order HABITATS)
    texture: "SeafloorTexture"
    mounds: np.ndarray | None = None  # (K, 4) north, east, height, radius (m) of each mound, as generated

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape  # type: ignore[return-value]

    @property
    def north_m(self) -> np.ndarray:
        return self.north0_m + self.cell_m * np.arange(self.shape[0])

    @property
    def east_m(self) -> np.ndarray:
        return self.east0_m + self.cell_m * np.arange(self.shape[1])

    @property
    def habitat(self) -> np.ndarray:
        """(ny, nx) uint8 index into HABITATS of the dominant class per cell."""
        return np.argmax(self.habitat_weights, axis=0).astype(np.uint8)

    def depth_at(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """Bilinear seafloor depth (m, positive down) at points; the mesh is exactly this bilinear-per-triangle
        surface only at vertices, which is all the altitude controller needs."""
        return _bilinear(self.depth_m, (np.asarray(north_m) - self.north0_m) / self.cell_m,
                         (np.asarray(east_m) - self.east0_m) / self.cell_m)

    def habitat_weights_at(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """(4, N) soft class weights at points (bilinear)."""
        import cv2

        if getattr(self, "_weights_hwc", None) is None:
            self._weights_hwc = np.ascontiguousarray(np.moveaxis(self.habitat_weights, 0, -1), dtype=np.float32)
        fi = ((np.asarray(north_m, dtype=np.float64).ravel() - self.north0_m) / self.cell_m)
        fj = ((np.asarray(east_m, dtype=np.float64).ravel() - self.east0_m) / self.cell_m)
        n = fi.size
        pad = (-n) % 1024
        mi = np.concatenate([fi, np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)
        mj = np.concatenate([fj, np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)
        out = cv2.remap(self._weights_hwc, mj, mi, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return np.ascontiguousarray(out.reshape(-1, 4)[:n].T)

    def albedo(self, north_m: np.ndarray, east_m: np.ndarray, gsd_m: float, min_wavelength_px: float = 3.0
               ) -> np.ndarray:
        """(N, 3) float32 linear RGB albedo in [0, 1] at points, band-limited for a ground sample distance."""
        return self.texture.albedo(north_m, east_m, self.habitat_weights_at(north_m, east_m), gsd_m,
                                   min_wavelength_px)

    def mesh(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the heightfield: vertices (V, 3) float64 NED (north, east, depth) and faces (F, 3) int32.

        Each grid square is split along the same diagonal; normals of the faces point up (towards -z) in the
        right-handed NED frame when the vertex order is taken as given.
        """
        d = self.depth_m[::stride, ::stride]
        ny, nx = d.shape
        n = self.north0_m + self.cell_m * stride * np.arange(ny)
        e = self.east0_m + self.cell_m * stride * np.arange(nx)
        N, E = np.meshgrid(n, e, indexing="ij")
        vertices = np.column_stack([N.ravel(), E.ravel(), d.ravel()])
        idx = np.arange(ny * nx).reshape(ny, nx)
        a, b, c, dd = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        # (north, east, down) is right-handed; a->c->b winds so that the normal is -z (up).
        faces = np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, dd])]).astype(np.int32)
        return vertices, faces


class SeafloorTexture:
    """Procedural multi-scale colour texture; deterministic for a seed."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng([seed, 7331])
        self.tiles = [_periodic_noise_tile(rng) for _ in range(3)]
        n = len(OCTAVES_M) + 2  # the octaves, a colour-mix field and a second "blob" field
        self.angles_rad = rng.uniform(0, 2 * np.pi, n)
        self.offsets_px = rng.uniform(0, _TILE_PX, (n, 2))

    def _octave(self, k: int, wavelength_m: float, dn: np.ndarray, de: np.ndarray, ref: tuple[float, float]
                ) -> np.ndarray:
        """Noise octave k at points given as float32 offsets (dn, de) from a float64 reference point."""
        import cv2

        scale = _TILE_PX / (wavelength_m * _TILE_CYCLES)
        c, s = np.cos(self.angles_rad[k]) * scale, np.sin(self.angles_rad[k]) * scale
        # The reference point's tile coordinate in float64, wrapped; the offsets stay small enough for float32.
        u0 = (c * ref[1] - s * ref[0] + self.offsets_px[k, 0]) % _TILE_PX
        v0 = (s * ref[1] + c * ref[0] + self.offsets_px[k, 1]) % _TILE_PX
        u = np.float32(c) * de - np.float32(s) * dn + np.float32(u0)
        v = np.float32(s) * de + np.float32(c) * dn + np.float32(v0)
        # remap's fixed-point maps saturate beyond 32767: wrap (by a multiply and floor, cheaper than np.mod)
        u -= np.floor(u * np.float32(1.0 / _TILE_PX)) * np.float32(_TILE_PX)
        v -= np.floor(v * np.float32(1.0 / _TILE_PX)) * np.float32(_TILE_PX)
        return cv2.remap(self.tiles[k % 3], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def albedo(self, north_m: np.ndarray, east_m: np.ndarray, weights: np.ndarray, gsd_m: float,
               min_wavelength_px: float = 3.0) -> np.ndarray:
        """(N, 3) float32 albedo at points given their (4, N) habitat weights and the ground sample distance."""
        north_m = np.asarray(north_m, dtype=np.float64).ravel()
        east_m = np.asarray(east_m, dtype=np.float64).ravel()
        n = north_m.size
        ref = (float(north_m.mean()), float(east_m.mean())) if n else (0.0, 0.0)  # any nearby point would do
        pad = (-n) % 1024  # remap wants 2-D maps of at most 32767 columns
        dn = np.concatenate([north_m - ref[0], np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)
        de = np.concatenate([east_m - ref[1], np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)

        def octave(k: int, wavelength_m: float) -> np.ndarray:
            return self._octave(k, wavelength_m, dn, de, ref).ravel()[:n]
        # Stack the octaves that this resolution resolves, then mix them per class with one small matmul.
        rows, amps = [], []
        for k, w in enumerate(OCTAVES_M):
            fade = float(np.clip((w / gsd_m - min_wavelength_px) / min_wavelength_px, 0.0, 1.0))
            if fade > 0:
                rows.append(octave(k, w))
                amps.append([fade * _CLASS_LOOK[name][2][k] for name in HABITATS])
        # Pebble/coral "blobs" at ~4 cm: rectified noise gives isolated bright spots (good SIFT blobs).
        wb = 0.045
        fade_b = float(np.clip((wb / gsd_m - min_wavelength_px) / min_wavelength_px, 0.0, 1.0))
        if fade_b > 0:
            rows.append(np.maximum(octave(len(OCTAVES_M) + 1, wb) - 0.8, 0))
            amps.append([fade_b * a for a in (0.25, 0.9, 0.7, 0.0)])
        lum = np.ones((len(HABITATS), n), np.float32)
        if rows:
            lum += np.asarray(amps, np.float32).T @ np.stack(rows)
        np.clip(lum, 0.05, 3.0, out=lum)
        mix = np.clip(0.5 + 0.6 * octave(len(OCTAVES_M), 1.5), 0.0, 1.0)
        wl = weights.astype(np.float32) * lum  # (4, N)
        base = np.asarray([_CLASS_LOOK[name][0] for name in HABITATS], np.float32)  # (4, 3)
        delta = np.asarray([_CLASS_LOOK[name][1] for name in HABITATS], np.float32) - base
        rgb = (base.T @ wl + (delta.T @ wl) * mix).T
        return np.clip(rgb, 0.01, 1.0)


def make_terrain(cfg: TerrainConfig, area_north_m: tuple[float, float], area_east_m: tuple[float, float],
                 seed: int, survey_area: tuple[tuple[float, float], tuple[float, float]] | None = None) -> Terrain:
    """Generate the seafloor over a north/east extent (the survey area plus margin).

    Args:
        area_north_m, area_east_m: (min, max) of the modelled extent, m in the local frame.
        survey_area: ((n_min, n_max), (e_min, e_max)) where `min_mounds` mounds must lie; defaults to the extent.
    """
    rng = np.random.default_rng([seed, 1009])
    cell = cfg.cell_m
    ny = int(np.ceil((area_north_m[1] - area_north_m[0]) / cell)) + 1
    nx = int(np.ceil((area_east_m[1] - area_east_m[0]) / cell)) + 1
    if ny * nx > 40e6:
        raise ValueError(f"terrain grid {ny} x {nx} is too large; raise terrain.cell_m (now {cell} m)")
    n0, e0 = area_north_m[0], area_east_m[0]
    N = (n0 + cell * np.arange(ny))[:, None]
    E = (e0 + cell * np.arange(nx))[None, :]
    cn, ce = 0.5 * (area_north_m[0] + area_north_m[1]), 0.5 * (area_east_m[0] + area_east_m[1])

    # Broad plain: slope plus undulation.
    az = np.deg2rad(cfg.slope_azimuth_deg)
    depth = cfg.base_depth_m + np.tan(np.deg2rad(cfg.slope_deg)) * ((N - cn) * np.cos(az) + (E - ce) * np.sin(az))
    depth = depth + cfg.undulation_m * _smooth_noise((ny, nx), cell, 10.0, rng)

    # Mounds: reef caps with rubble skirts.
    area_m2 = (area_north_m[1] - area_north_m[0]) * (area_east_m[1] - area_east_m[0])
    n_mounds = rng.poisson(cfg.mounds_per_100m2 * area_m2 / 100.0)
    (sn0, sn1), (se0, se1) = survey_area or (area_north_m, area_east_m)
    centres = np.column_stack([rng.uniform(*area_north_m, n_mounds), rng.uniform(*area_east_m, n_mounds)])
    inside = np.column_stack([rng.uniform(sn0, sn1, cfg.min_mounds), rng.uniform(se0, se1, cfg.min_mounds)])
    centres = np.concatenate([inside, centres])
    heights = rng.uniform(*cfg.mound_height_m, len(centres))
    radii = rng.uniform(*cfg.mound_radius_m, len(centres))
    edge_noise = _smooth_noise((ny, nx), cell, 1.2, rng)
    reef = cfg.mound_profile == "reef"
    if reef:
        # A stream of its own, so that the dome terrain's draws (and the flat presets' dives) stay as they were
        rng_reef = np.random.default_rng([seed, 1013])
        lobes = _smooth_noise((ny, nx), cell, 0.3, rng_reef)
        terrace = _smooth_noise((ny, nx), cell, 0.8, rng_reef)
        keep = []
        for k in range(len(centres)):  # the survey-area mounds come first, so they are kept
            if all(np.hypot(*(centres[k] - centres[m])) >= radii[k] + radii[m] + cfg.mound_spacing_m for m in keep):
                keep.append(k)
        centres, heights, radii = centres[keep], heights[keep], radii[keep]
    reef_w = np.zeros((ny, nx))
    skirt_w = np.zeros((ny, nx))
    mound_h = np.zeros((ny, nx))
    for (mn, me), h, r in zip(centres, heights, radii):
        reach = 2.0 * r
        i0, i1 = np.clip([int((mn - reach - n0) / cell), int((mn + reach - n0) / cell) + 2], 0, ny)
        j0, j1 = np.clip([int((me - reach - e0) / cell), int((me + reach - e0) / cell) + 2], 0, nx)
        if i1 <= i0 or j1 <= j0:
            continue
        aspect = rng.uniform(0.7, 1.0)
        rot = rng.uniform(0, np.pi)
        dn, de = N[i0:i1] - mn, E[:, j0:j1] - me
        a = (dn * np.cos(rot) + de * np.sin(rot)) / aspect
        b = -dn * np.sin(rot) + de * np.cos(rot)
        if not reef:
            rho = np.sqrt(a * a + b * b) / r * (1.0 + 0.15 * edge_noise[i0:i1, j0:j1])
            mound_h[i0:i1, j0:j1] = np.maximum(mound_h[i0:i1, j0:j1], h * _smoothstep(1.7, 0.35, rho) ** 1.5)
            reef_w[i0:i1, j0:j1] = np.maximum(reef_w[i0:i1, j0:j1], _smoothstep(1.05, 0.9, rho))
            skirt_w[i0:i1, j0:j1] = np.maximum(skirt_w[i0:i1, j0:j1], _smoothstep(1.75, 1.5, rho))
            continue
        # Bommie: a lobed outline (rho = 1), an outer wall to a terrace, a stepped inner wall, a low dome on top
        rho = np.sqrt(a * a + b * b) / r * (1.0 + 0.15 * edge_noise[i0:i1, j0:j1] + 0.07 * lobes[i0:i1, j0:j1])
        rho_t = 0.6 + 0.08 * terrace[i0:i1, j0:j1]
        wall = cfg.mound_wall_m
        outer = _smoothstep(0.0, wall, (1.0 - rho) * r)
        inner = _smoothstep(0.0, wall, (rho_t - rho) * r)
        dome = np.clip(1.0 - (rho / rho_t) ** 2, 0.0, 1.0)
        shape = 0.62 * outer + 0.26 * inner + 0.12 * inner * dome  # 1 at the top
        mound_h[i0:i1, j0:j1] = np.maximum(mound_h[i0:i1, j0:j1], h * shape)
        reef_w[i0:i1, j0:j1] = np.maximum(reef_w[i0:i1, j0:j1], _smoothstep(1.05, 0.97, rho))
        skirt_w[i0:i1, j0:j1] = np.maximum(skirt_w[i0:i1, j0:j1], _smoothstep(1.6, 1.3, rho))

    # Rubble and rock patches on the plain.
    f_rub = _smooth_noise((ny, nx), cell, 2.5, rng)
    f_rock = _smooth_noise((ny, nx), cell, 4.0, rng)
    t_rub = np.quantile(f_rub, 1 - cfg.rubble_fraction) if cfg.rubble_fraction > 0 else np.inf
    t_rock = np.quantile(f_rock, 1 - cfg.rock_fraction) if cfg.rock_fraction > 0 else np.inf
    rubble_w = np.maximum(skirt_w - reef_w, 0) + _smoothstep(t_rub - 0.1, t_rub + 0.1, f_rub) * (1 - skirt_w)
    rubble_w = np.clip(rubble_w, 0, 1) * (1 - reef_w)
    rock_w = _smoothstep(t_rock - 0.05, t_rock + 0.05, f_rock) * (1 - reef_w) * (1 - rubble_w)
    sand_w = np.clip(1 - reef_w - rubble_w - rock_w, 0, 1)
    weights = np.stack([sand_w, rubble_w, reef_w, rock_w]).astype(np.float32)
    weights /= np.maximum(weights.sum(axis=0, keepdims=True), 1e-6)
    if cfg.habitat_layout == "zones":
        # Drawn from a stream of its own after the layout above, so the other draws (relief) stay as they were
        weights = _zone_weights(cfg, N, E, (ny, nx), (sn0, se0), np.random.default_rng([seed, 1019]))

    # Small relief per class: coral heads on reef, cobbles on rubble, ripples on sand, a step up onto rock.
    coral = 0.12 * _smooth_noise((ny, nx), cell, 0.35, rng)
    cobbles = cfg.rubble_height_m * np.abs(_smooth_noise((ny, nx), cell, max(0.12, 3 * cell), rng))
    ripple_dir = np.deg2rad(cfg.ripple_azimuth_deg) + np.deg2rad(20) * _smooth_noise((ny, nx), cell, 6.0, rng)
    across = N * -np.sin(ripple_dir) + E * np.cos(ripple_dir)
    phase = 2 * np.pi * across / cfg.ripple_wavelength_m + 1.5 * _smooth_noise((ny, nx), cell, 3.0, rng)
    ripples = cfg.ripple_height_m * (np.sin(phase) + 0.25 * np.sin(2 * phase))
    height = (mound_h + weights[2] * coral + weights[1] * cobbles + weights[0] * ripples + weights[3] * 0.12)
    depth = depth - height

    logger.debug("terrain: %d x %d cells of %.3f m, %d mounds, depth %.2f..%.2f m", ny, nx, cell, len(centres),
                 depth.min(), depth.max())
    mounds = np.column_stack([centres, heights, radii]) if len(centres) else np.zeros((0, 4))
    return Terrain(n0, e0, cell, depth, weights, SeafloorTexture(seed), mounds)


def _zone_weights(cfg: TerrainConfig, N: np.ndarray, E: np.ndarray, shape: tuple[int, int],
                  origin_ne: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """(4, ny, nx) float32 soft class weights of the "zones" layout (see TerrainConfig.habitat_layout).

    Zone centres sit on a jittered grid of `zone_size_m`, half a zone in from the survey area's south-west corner;
    the classes repeat in 2 x 2 blocks (a random order of the four), so any area two or more zones across holds each
    class in about equal shares, which an independent draw per zone would not give over the few zones a survey
    crosses.
    """
    ny, nx = shape
    size = cfg.zone_size_m
    order = rng.permutation(len(HABITATS))
    n_lo, n_hi = float(N[0, 0]), float(N[-1, 0])
    e_lo, e_hi = float(E[0, 0]), float(E[0, -1])
    i_range = range(int(np.floor((n_lo - origin_ne[0]) / size)) - 1, int(np.ceil((n_hi - origin_ne[0]) / size)) + 1)
    j_range = range(int(np.floor((e_lo - origin_ne[1]) / size)) - 1, int(np.ceil((e_hi - origin_ne[1]) / size)) + 1)
    # Jitter the centres by up to 15 % of a zone: irregular enough not to read as a grid, small enough that no zone
    # is squeezed out between its neighbours
    jitter = rng.uniform(-0.15, 0.15, (len(i_range), len(j_range), 2)) * size
    warp = max(size / 3.0, 4 * cfg.cell_m)
    wn = N + cfg.zone_warp_m * _smooth_noise(shape, cfg.cell_m, warp, rng)
    we = E + cfg.zone_warp_m * _smooth_noise(shape, cfg.cell_m, warp, rng)
    dist = np.full((len(HABITATS), ny, nx), np.inf)
    for a, i in enumerate(i_range):
        for b, j in enumerate(j_range):
            cn = origin_ne[0] + (i + 0.5) * size + jitter[a, b, 0]
            ce = origin_ne[1] + (j + 0.5) * size + jitter[a, b, 1]
            k = order[2 * (i % 2) + (j % 2)]
            np.minimum(dist[k], np.hypot(wn - cn, we - ce), out=dist[k])
    # Softmax of the distance to each class's nearest centre: the argmax is the (warped) Voronoi partition, and
    # across a border the distance difference grows about 2 m per m, so the weights blend over zone_border_m.
    logits = -(dist - dist.min(axis=0, keepdims=True)) / max(cfg.zone_border_m / 2.0, 1e-6)
    weights = np.exp(logits)
    weights /= weights.sum(axis=0, keepdims=True)
    return weights.astype(np.float32)


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _smooth_noise(shape: tuple[int, int], cell_m: float, wavelength_m: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian random field with features of about `wavelength_m`, unit standard deviation (FFT filtering)."""
    ny, nx = shape
    # Work on a coarser grid when the wavelength spans many cells: same field statistics, far less work.
    step = max(1, int(wavelength_m / cell_m / 8))
    my, mx = ny // step + 2, nx // step + 2
    white = rng.standard_normal((my, mx))
    fy = np.fft.fftfreq(my, d=cell_m * step)[:, None]
    fx = np.fft.rfftfreq(mx, d=cell_m * step)[None, :]
    sigma_f = 1.0 / (np.pi * wavelength_m)
    field = np.fft.irfft2(np.fft.rfft2(white) * np.exp(-0.5 * (fx * fx + fy * fy) / sigma_f**2), s=(my, mx))
    field /= max(field.std(), 1e-12)
    if step > 1:
        from scipy.ndimage import zoom

        field = zoom(field, step, order=1)[:ny, :nx]
    return field[:ny, :nx]


def _periodic_noise_tile(rng: np.random.Generator) -> np.ndarray:
    """A periodic band-limited noise tile (float32, unit std) with a dominant frequency of _TILE_CYCLES per tile."""
    white = rng.standard_normal((_TILE_PX, _TILE_PX))
    f = np.fft.fftfreq(_TILE_PX, d=1.0 / _TILE_PX)
    fr = np.hypot(f[:, None], np.fft.rfftfreq(_TILE_PX, d=1.0 / _TILE_PX)[None, :])
    band = np.exp(-0.5 * (np.log2(np.maximum(fr, 1e-3) / _TILE_CYCLES) / 0.55) ** 2)
    tile = np.fft.irfft2(np.fft.rfft2(white) * band, s=(_TILE_PX, _TILE_PX))
    return (tile / tile.std()).astype(np.float32)


def _bilinear(grid: np.ndarray, fi: np.ndarray, fj: np.ndarray) -> np.ndarray:
    ny, nx = grid.shape
    fi = np.clip(fi, 0, ny - 1.000001)
    fj = np.clip(fj, 0, nx - 1.000001)
    i = np.floor(fi).astype(np.int64)
    j = np.floor(fj).astype(np.int64)
    di, dj = fi - i, fj - j
    return ((grid[i, j] * (1 - dj) + grid[i, j + 1] * dj) * (1 - di)
            + (grid[i + 1, j] * (1 - dj) + grid[i + 1, j + 1] * dj) * di)



