"""Image preprocessing, the first step of the Sirius pipeline: raw 16-bit to float, Bayer demosaicing, and lighting /
colour compensation learned over the dive's images.

ACFR stores the left (colour) camera as a raw 16-bit RGGB Bayer mosaic and the right camera as 16-bit grey.
`load_raw_image` returns float32 in [0, 1]: (H, W, 3) RGB for a Bayer image, (H, W) for grey.

`ColourModel` compensates the lighting cone / vignetting and the wavelength-dependent attenuation of water:
  1. an altitude model per channel, log(mean_c) = a_c - b_c * altitude_m (light travels ~2 x altitude), fitted by
     least squares over the images' means;
  2. a per-pixel, per-channel mean and standard deviation of the altitude-normalised images (grey-world style,
     the "mean/variance normalisation" of Johnson-Roberson et al. 2010), kept on a coarse grid;
  3. apply(): corrected = target_mean + target_std * (I / exp(a_c - b_c h) - mean_pc) / std_pc, clipped to [0, 1].
So every channel ends with the same mean and spread at every pixel: the colour cast, the vignetting and the
altitude-dependent darkening are removed together.

The range-aware model (`ColourModel.fit_range`, the default of the colour_model stage) follows the image formation
instead: a pixel's brightness is its albedo times a lighting term that depends on where it lies in the image (the
strobes' beam pattern, their incidence and the lens vignetting) and on its range to the camera (the 1/d^2 spread of
the strobes' light and the water's attenuation on the way there and back), plus a little backscatter. Per channel k
and per cell (u, v) of the statistics grid,
    log I_k = log albedo + A_k(u, v) + B_k(u, v) (r - r0) + C_k(u, v) (r - r0)^2
with r the cell's range to the seabed (from the pair's stereo points, `range_grid`), fitted by iteratively
reweighted (Huber) least squares over the cells of many images (the dive's mean albedo is absorbed in A: the grey
world assumption, over many images), smoothed over the grid, and evaluated only within the ranges each cell saw.
The image-space terms make the strobes' pattern free to change with range (it does: two strobes 0.75 m fore and
aft light a close seabed as two pools). apply() divides the image by exp(model), so the result is proportional to
the albedo: contrast is kept, not normalised, and no colour is invented at a range the fit never saw.
Backscatter (veiling light, additive) is not separated: from cell means alone it cannot be told from the lighting's
range terms, which absorb it at the dive's mean albedo; it is what is left in the red channel at the longest ranges.
Fallback where a pixel has no range (no stereo points near it, or none at all): the range of a flat seabed at the
image's DVL altitude (r = altitude x |ray| / ray_z), else the reference range r0 (the image-space pattern alone).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

# OpenCV names a Bayer pattern after the 2x2 block starting at pixel (1, 1), not (0, 0): a sensor whose first row
# starts R G (RGGB) is OpenCV's "BayerBG". Verified by tests/stereo/test_preprocess.py on a synthetic mosaic.
_BAYER_TO_RGB = {"rggb": "COLOR_BayerBG2RGB", "bggr": "COLOR_BayerRG2RGB", "grbg": "COLOR_BayerGB2RGB",
                 "gbrg": "COLOR_BayerGR2RGB"}


def to_float(image: np.ndarray) -> np.ndarray:
    """uint8 / uint16 / float image -> float32 in [0, 1]."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    return np.clip(image.astype(np.float32), 0.0, 1.0)


def demosaic(raw: np.ndarray, bayer: str = "rggb", as_float: bool = True) -> np.ndarray:
    """Demosaic a single-channel Bayer mosaic (uint8/uint16/float) into (H, W, 3) float32 RGB in [0, 1] (or, with
    as_float=False, RGB in the mosaic's integer type)."""
    rgb = _from_bayer(raw, bayer, "RGB")
    return to_float(rgb) if as_float else rgb


def _from_bayer(raw: np.ndarray, bayer: str, to: str) -> np.ndarray:
    """OpenCV's Bayer conversion of a mosaic to "RGB" or "GRAY", in the mosaic's integer type (floats: 16 bit)."""
    import cv2

    code = _BAYER_TO_RGB.get(bayer.lower())
    if code is None:
        raise ValueError(f"unknown Bayer pattern {bayer!r}; expected one of {sorted(_BAYER_TO_RGB)}")
    if raw.ndim != 2:
        raise ValueError(f"a Bayer mosaic must be 2-D, got shape {raw.shape}")
    if raw.dtype not in (np.uint8, np.uint16):
        # cvtColor's Bayer path takes 8/16-bit only: quantise floats to 16 bit
        raw = np.round(np.clip(raw, 0, 1) * 65535).astype(np.uint16)
    return cv2.cvtColor(raw, getattr(cv2, code.replace("2RGB", f"2{to}")))


@dataclass(frozen=True)
class Levels:
    """The camera's black and white levels in the files' own digital numbers. A 12-bit camera writes 0..4095 into
    16-bit TIFFs: read as if it filled the container, its images are 16 times too dark, and SIFT, whose contrast
    threshold is absolute, finds nothing in them."""

    black: float = 0.0
    white: float | None = None
    """None: the container's full scale (255, 65535, or 1.0 for floats)."""

    def normalise(self, img: np.ndarray) -> np.ndarray:
        """The image with [black, white] stretched onto the container's full scale (same dtype, saturated), so that
        everything downstream can take the container's scale as the camera's."""
        full = full_scale(img.dtype)
        white = full if self.white is None else float(self.white)
        if self.black == 0 and white == full:
            return img
        if not white > self.black:
            raise ValueError(f"white level {white} is not above the black level {self.black}")
        gain = full / (white - self.black)
        if img.dtype == np.uint8:
            import cv2

            return cv2.convertScaleAbs(img, alpha=gain, beta=-self.black * gain)  # rounds and saturates
        x = img.astype(np.float32)
        x -= self.black
        x *= gain
        if img.dtype == np.uint16:
            return np.clip(x, 0, full, out=x).round().astype(np.uint16)
        return np.clip(x, 0.0, 1.0, out=x)


def full_scale(dtype) -> float:
    """The container's full scale: 255 (uint8), 65535 (uint16), 1.0 (floats)."""
    dtype = np.dtype(dtype)
    if dtype == np.uint8:
        return 255.0
    if dtype == np.uint16:
        return 65535.0
    return 1.0


def _imread(path: str | Path, bayer: str | None, levels: Levels | None = None) -> np.ndarray:
    """The file as stored (cv2.IMREAD_UNCHANGED), its levels stretched to the container's scale; a clear error for
    a missing, empty or unreadable file, or a mosaic that is not one."""
    import cv2

    from core.errors import SensorDataError

    from core.image_source import in_bag, read_bag_image

    if in_bag(path):  # a ROS bag's image message, decoded from the bag (no file)
        img = read_bag_image(path)
    else:
        try:
            size = os.path.getsize(path)
        except OSError:
            raise SensorDataError(f"{path}: cannot read the image: no such file") from None
        if size == 0:
            raise SensorDataError(f"{path}: cannot read the image: empty file (0 bytes)")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SensorDataError(f"{path}: cannot read the image (truncated or not an image file)")
    if bayer and img.ndim != 2:
        raise SensorDataError(f"{path}: expected a single-channel Bayer mosaic, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise SensorDataError(f"{path}: unsupported pixel type {img.dtype} (expected 8/16-bit integers or floats)")
    if img.dtype == np.float64:
        img = img.astype(np.float32)
    return levels.normalise(img) if levels is not None else img


def load_raw_image(path: str | Path, bayer: str | None, as_float: bool = True,
                   levels: Levels | None = None) -> np.ndarray:
    """Read an image file as float32 in [0, 1] (as_float=False: in the file's own type, e.g. uint16).

    Args:
        path: a 16-bit (or 8-bit) TIFF/PNG/JPEG.
        bayer: the mosaic pattern of a raw colour camera ("rggb" for ACFR's left camera), or None for an image that is
            already grey or colour. A colour file read with bayer=None is returned as RGB.
    Returns:
        (H, W, 3) RGB when demosaiced or colour, (H, W) for grey.
    """
    import cv2

    img = _imread(path, bayer, levels)
    if bayer:
        return demosaic(img, bayer, as_float)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return to_float(img) if as_float else img


def load_raw_grey(path: str | Path, bayer: str | None, levels: Levels | None = None) -> np.ndarray:
    """Read an image file as one grey channel in its own type (uint8/uint16; what the feature detector takes).

    A Bayer mosaic goes straight to grey with OpenCV's Bayer-to-grey conversion (the luminance of the bilinear
    demosaic, as to_grey(load_raw_image(...)) to within a grey level) without the float RGB image in between: a
    third of the cost for a stage that only needs features.
    """
    import cv2

    img = _imread(path, bayer, levels)
    if bayer:
        return _from_bayer(img, bayer, "GRAY")
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return img


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB or (H, W) float -> (H, W) float32 luminance."""
    if image.ndim == 2:
        return image.astype(np.float32, copy=False)
    return (image[..., 0] * 0.299 + image[..., 1] * 0.587 + image[..., 2] * 0.114).astype(np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def range_grid(points_cam_m: np.ndarray, uv_px: np.ndarray, image_size: tuple[int, int],
               grid_shape: tuple[int, int], sigma_cells: float = 1.5, min_weight: float = 0.05) -> np.ndarray:
    """Range (m) from the camera to the seabed at each cell of an image's statistics grid, from its stereo points.

    Args:
        points_cam_m: (N, 3) points in the camera frame (the range is their distance from its centre).
        uv_px: (N, 2) their pixel positions in the image of `image_size` (w, h).
        grid_shape: (gh, gw) of the grid.
        sigma_cells: the points' ranges are averaged with a Gaussian of this many cells (normalised convolution), so
            a cell between points takes its neighbours' range.
        min_weight: cells whose Gaussian weight of points is below this stay NaN (no point within ~3 sigma).
    Returns:
        (gh, gw) float64, NaN where no point is near.
    """
    import cv2

    gh, gw = grid_shape
    out = np.full((gh, gw), np.nan)
    pts = np.asarray(points_cam_m, float).reshape(-1, 3)
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    if len(pts) == 0 or len(uv) != len(pts):
        return out
    r = np.linalg.norm(pts, axis=1)
    w, h = image_size
    ok = np.isfinite(r) & (r > 0.05) & np.all(np.isfinite(uv), axis=1)
    if ok.sum() >= 5:
        # a mismatched stereo point can lie metres off: the points' own spread bounds what is kept
        med = np.median(r[ok])
        mad = 1.4826 * np.median(np.abs(r[ok] - med)) + 0.02 * med
        ok &= np.abs(r - med) <= 6 * mad
    gx = np.floor(uv[ok, 0] * gw / w).astype(int)
    gy = np.floor(uv[ok, 1] * gh / h).astype(int)
    inside = (gx >= 0) & (gx < gw) & (gy >= 0) & (gy < gh)
    if not inside.any():
        return out
    cell = gy[inside] * gw + gx[inside]
    total = np.bincount(cell, weights=r[ok][inside], minlength=gh * gw).reshape(gh, gw)
    count = np.bincount(cell, minlength=gh * gw).reshape(gh, gw).astype(float)
    k = int(2 * np.ceil(3 * sigma_cells) + 1)
    total = cv2.GaussianBlur(total, (k, k), sigma_cells, borderType=cv2.BORDER_CONSTANT)
    count = cv2.GaussianBlur(count, (k, k), sigma_cells, borderType=cv2.BORDER_CONSTANT)
    good = count >= min_weight
    out[good] = total[good] / count[good]
    return out


def ray_scale_grid(K: np.ndarray, image_size: tuple[int, int], grid_shape: tuple[int, int]) -> np.ndarray:
    """(gh, gw) |ray| / ray_z at each grid cell's centre of a camera with intrinsics K at `image_size` (w, h): the
    range to a flat seabed facing the camera is the altitude times this (lens distortion left out: a fallback)."""
    gh, gw = grid_shape
    w, h = image_size
    u = (np.arange(gw) + 0.5) * w / gw
    v = (np.arange(gh) + 0.5) * h / gh
    x = (u[None, :] - K[0, 2]) / K[0, 0]
    y = (v[:, None] - K[1, 2]) / K[1, 1]
    return np.sqrt(1.0 + x * x + y * y)


@dataclass
class ColourModel:
    """Per-pixel, per-channel mean/variance normalisation plus a per-channel altitude attenuation model.

    Fields (arrays on a coarse grid, (gh, gw, C)):
        mean, std: statistics of the altitude-normalised images at each grid pixel and channel.
        log_gain, atten_per_m: (C,) the altitude model log(mean_c) = log_gain_c - atten_per_m_c * altitude_m.
        ref_altitude_m: the altitude used when apply() is given None.
        image_shape: (H, W) of the images it was fitted on (apply() rescales the grid to any size).
    """

    mean: np.ndarray
    std: np.ndarray
    log_gain: np.ndarray
    atten_per_m: np.ndarray
    ref_altitude_m: float
    image_shape: tuple[int, int]
    target_mean: float = 0.45
    target_std: float = 0.15
    n_images: int = 0
    range_coef: np.ndarray | None = None
    """Range-aware model (fit_range): (gh, gw, C, 3) coefficients A, B, C of log I = A + B dr + C dr^2, dr = r - r0;
    None for the altitude model."""
    range_ref_m: float = 0.0
    """r0 (m): the median range of the fit."""
    range_lo_m: np.ndarray | None = None
    range_hi_m: np.ndarray | None = None
    """(gh, gw) the ranges each cell saw in the fit (2nd and 98th percentiles): apply() clamps to them."""
    ray_scale: np.ndarray | None = None
    """(gh, gw) |ray| / ray_z at each cell's centre: a flat seabed at altitude h lies at range h * ray_scale."""

    @property
    def n_channels(self) -> int:
        return int(self.mean.shape[2])

    @property
    def kind(self) -> str:
        """"range" (fit_range) or "altitude" (fit)."""
        return "altitude" if self.range_coef is None else "range"

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (int(self.mean.shape[0]), int(self.mean.shape[1]))

    @staticmethod
    def statistics_grid(image: np.ndarray, grid_width_px: int = 64) -> np.ndarray:
        """One image's statistics grid (gh, gw, C) float64: the image area-averaged to grid_width_px columns (the
        rows follow its aspect ratio). What `fit` learns from; it may be made where the image is read."""
        import cv2

        img = np.asarray(image, dtype=np.float32)
        h, w = img.shape[:2]
        gw = min(grid_width_px, w)
        gh = max(1, round(gw * h / w))
        s = cv2.resize(img, (gw, gh), interpolation=cv2.INTER_AREA)
        return (s[..., None] if s.ndim == 2 else s).astype(np.float64)

    @classmethod
    def fit(cls, images_iter: Iterable[np.ndarray], altitudes: Iterable[float | None] | None = None,
            grid_width_px: int = 64, target_mean: float = 0.45, target_std: float = 0.15,
            min_std: float = 1e-3, min_altitude_range_m: float = 0.5) -> "ColourModel":
        """Learn the model from the dive's images (streamed: only the coarse sums are kept in memory).

        Args:
            images_iter: float images in [0, 1], (H, W, 3) or (H, W), all the same shape.
            altitudes: altitude (m) of each image, or None/NaN where unknown. None: no altitude model.
            grid_width_px: width of the statistics grid; the height follows the aspect ratio.
            min_altitude_range_m: fit the attenuation only when the altitudes span at least this much.
        """
        grids: list[np.ndarray] = []
        shape: tuple[int, int] | None = None
        for img in images_iter:
            if shape is None:
                shape = np.shape(img)[:2]
            elif np.shape(img)[:2] != shape:
                raise ValueError(f"ColourModel.fit: image of shape {np.shape(img)[:2]}, expected {shape} like the "
                                 "first")
            grids.append(cls.statistics_grid(img, grid_width_px))
        if shape is None:
            raise ValueError("ColourModel.fit: no images")
        return cls.fit_grids(grids, shape, altitudes, target_mean, target_std, min_std, min_altitude_range_m)

    @classmethod
    def fit_grids(cls, grids: Sequence[np.ndarray], image_shape: tuple[int, int],
                  altitudes: Iterable[float | None] | None = None, target_mean: float = 0.45,
                  target_std: float = 0.15, min_std: float = 1e-3,
                  min_altitude_range_m: float = 0.5) -> "ColourModel":
        """`fit` from the images' statistics grids (`statistics_grid`, all of one shape) and the (H, W) of the
        images they were made from."""
        if len(grids) == 0:
            raise ValueError("ColourModel.fit: no images")
        alts_iter = iter(altitudes) if altitudes is not None else None
        alts: list[float] = []
        for _ in grids:
            a = next(alts_iter, None) if alts_iter is not None else None
            alts.append(np.nan if a is None else float(a))
        stack = np.stack(grids)  # (N, gh, gw, C), tiny
        alt = np.asarray(alts, dtype=float)
        C = stack.shape[3]
        means = np.maximum(stack.mean(axis=(1, 2)), 1e-6)  # (N, C)
        ok = np.isfinite(alt)
        log_gain = np.log(means).mean(axis=0)
        atten = np.zeros(C)
        ref_alt = float(np.median(alt[ok])) if ok.any() else 0.0
        # the attenuation is only observable over a useful altitude range; below it, albedo changes would alias
        if ok.sum() >= 3 and np.ptp(alt[ok]) > min_altitude_range_m:
            A = np.column_stack([np.ones(ok.sum()), -alt[ok]])
            coef, *_ = np.linalg.lstsq(A, np.log(means[ok]), rcond=None)
            log_gain, atten = coef[0], coef[1]
        gains = np.exp(log_gain[None, :] - atten[None, :] * np.where(ok, alt, ref_alt)[:, None])  # (N, C)
        norm = stack / gains[:, None, None, :]
        mean = norm.mean(axis=0)
        std = np.maximum(norm.std(axis=0), min_std)
        if len(stack) == 1:
            std = np.full_like(mean, max(float(norm.std()), min_std))
        logger.debug("ColourModel.fit: %d images, altitude attenuation per channel %s /m", len(stack), atten)
        return cls(mean.astype(np.float32), std.astype(np.float32), np.asarray(log_gain, float),
                   np.asarray(atten, float), ref_alt, (int(image_shape[0]), int(image_shape[1])), target_mean,
                   target_std, len(stack))

    @classmethod
    def fit_range(cls, grids: Sequence[np.ndarray], range_grids: Sequence[np.ndarray | None],
                  image_shape: tuple[int, int], ray_scale: np.ndarray,
                  altitudes: Iterable[float | None] | None = None, target_mean: float = 0.45,
                  smooth_cells: float = 1.0, huber_k: float = 1.5, iterations: int = 4,
                  min_range_spread_m: float = 0.1) -> "ColourModel":
        """The range-aware model (module docstring) from the images' statistics grids and their range grids.

        Args:
            grids: per image, its statistics grid (gh, gw, C) (`statistics_grid`).
            range_grids: per image, the range (m) of each grid cell (`range_grid`; NaN where unknown), or None.
            image_shape: (H, W) of the images the grids were made from.
            ray_scale: (gh, gw) `ray_scale_grid` of the camera, for the flat-seabed fallback.
            altitudes: per image, its altitude (m) or None/NaN: cells without a range take the flat seabed's.
            smooth_cells: Gaussian smoothing of the coefficient fields over the grid (the lighting is smooth).
            huber_k: Huber threshold in robust standard deviations of the residual (shadows, odd albedo).
            min_range_spread_m: a range slope is learnt at a cell as far as the ranges it saw spread more than
                this (ridge towards no range dependence below it: a dive flown at one altitude learns A alone).
        """
        import cv2

        base = cls.fit_grids(grids, image_shape, altitudes, target_mean)
        n = len(grids)
        if len(range_grids) != n:
            raise ValueError(f"ColourModel.fit_range: {len(range_grids)} range grids for {n} images")
        gh, gw, C = base.mean.shape
        ray_scale = np.asarray(ray_scale, float)
        if ray_scale.shape != (gh, gw):
            raise ValueError(f"ColourModel.fit_range: ray_scale of shape {ray_scale.shape}, grid is {(gh, gw)}")
        alts = list(altitudes) if altitudes is not None else [None] * n
        R = np.full((n, gh, gw), np.nan)
        for k in range(n):
            rg = range_grids[k]
            if rg is not None:
                R[k] = _resize_grid(np.asarray(rg, float), (gh, gw))
            a = alts[k] if k < len(alts) else None
            if a is not None and np.isfinite(a):
                R[k] = np.where(np.isfinite(R[k]), R[k], float(a) * ray_scale)
        stack = np.stack(grids).astype(float)  # (n, gh, gw, C)
        # dark (unlit) and saturated cells say nothing about the lighting
        ok = np.isfinite(R)[..., None] & (stack > 2e-3) & (stack < 0.98)
        if not ok.any():
            logger.warning("ColourModel.fit_range: no cell with a range; the altitude model is kept")
            return base
        r0 = float(np.median(R[np.isfinite(R)]))
        dr = np.nan_to_num(R - r0)[..., None]  # (n, gh, gw, 1)
        X = [np.ones_like(dr), dr, dr * dr]
        # ridge: a slope and a curvature only where the cell's ranges spread enough to tell them from albedo
        ridge = np.array([0.0, min_range_spread_m ** 2, min_range_spread_m ** 4])

        def solve(Y: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Per-cell robust fit of Y (n, gh, gw, C): coefficients (gh, gw, C, 3), robust residual scale (C,)."""
            wts = ok.astype(float)
            prior = np.array([np.median(Y[..., c][ok[..., c]]) if ok[..., c].any() else np.log(target_mean)
                              for c in range(C)])
            for _ in range(iterations):
                S = np.empty((gh, gw, C, 3, 3))
                b = np.empty((gh, gw, C, 3))
                for i in range(3):
                    b[..., i] = (wts * X[i] * Y).sum(axis=0)
                    for j in range(i, 3):
                        S[..., i, j] = S[..., j, i] = (wts * X[i] * X[j]).sum(axis=0)
                # one pseudo-sample of the channel's mean keeps a cell that no image lit well solvable
                S[..., 0, 0] += 1.0
                b[..., 0] += prior
                S = S + (S[..., 0, 0][..., None, None] * np.eye(3) * ridge)
                coef = np.linalg.solve(S, b[..., None])[..., 0]
                res = np.where(ok, Y - (coef[None, ..., 0] + coef[None, ..., 1] * dr + coef[None, ..., 2] * dr * dr),
                               np.nan)
                scale = 1.4826 * np.nanmedian(np.abs(res - np.nanmedian(res, axis=(0, 1, 2))), axis=(0, 1, 2))
                a = np.abs(np.nan_to_num(res)) / np.maximum(huber_k * scale, 1e-6)
                wts = ok * np.minimum(1.0, 1.0 / np.maximum(a, 1e-9))
            return coef, scale

        coef, _ = solve(np.log(np.clip(stack, 1e-4, None)), ok)
        if smooth_cells > 0:
            flat = coef.reshape(gh, gw, C * 3).astype(np.float32)
            k = int(2 * np.ceil(3 * smooth_cells) + 1)
            coef = cv2.GaussianBlur(flat, (k, k), smooth_cells, borderType=cv2.BORDER_REPLICATE).reshape(
                gh, gw, C, 3).astype(float)
        lo = np.nanpercentile(np.where(np.isfinite(R), R, np.nan), 2, axis=0)
        hi = np.nanpercentile(np.where(np.isfinite(R), R, np.nan), 98, axis=0)
        lo = np.where(np.isfinite(lo), lo, r0)
        hi = np.where(np.isfinite(hi), hi, r0)
        logger.debug("ColourModel.fit_range: %d images, r0 %.2f m, ranges %.2f-%.2f m", n, r0, lo.min(), hi.max())
        base.range_coef = coef
        base.range_ref_m = r0
        base.range_lo_m, base.range_hi_m = lo, hi
        base.ray_scale = ray_scale
        base.mean = np.exp(coef[..., 0]).astype(np.float32)  # the lighting at r0 (what a display of it shows)
        return base

    def cell_ranges(self, range_grid: np.ndarray | None = None, altitude_m: float | None = None) -> np.ndarray:
        """(gh, gw) the range used at each cell: `range_grid` (any grid size; NaN cells unknown), else the flat
        seabed at `altitude_m`, else r0."""
        gh, gw = self.grid_shape
        r = np.full((gh, gw), np.nan) if range_grid is None else _resize_grid(np.asarray(range_grid, float), (gh, gw))
        if altitude_m is not None and np.isfinite(altitude_m) and self.ray_scale is not None:
            r = np.where(np.isfinite(r), r, float(altitude_m) * self.ray_scale)
        return np.where(np.isfinite(r), r, self.range_ref_m)

    def log_lighting(self, range_grid: np.ndarray | None = None, altitude_m: float | None = None) -> np.ndarray:
        """(gh, gw, C) the range-aware model's log brightness of the dive's mean albedo at each cell."""
        if self.range_coef is None:
            raise ValueError("log_lighting: an altitude model has no range terms (fit_range makes them)")
        r = np.clip(self.cell_ranges(range_grid, altitude_m), self.range_lo_m, self.range_hi_m)
        dr = (r - self.range_ref_m)[..., None]
        c = self.range_coef
        return c[..., 0] + c[..., 1] * dr + c[..., 2] * dr * dr

    def gain(self, altitude_m: float | None) -> np.ndarray:
        """(C,) expected mean intensity of each channel at this altitude."""
        h = self.ref_altitude_m if altitude_m is None or not np.isfinite(altitude_m) else float(altitude_m)
        return np.exp(self.log_gain - self.atten_per_m * h)

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_maps"}

    def _affine_maps(self, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) maps (h, w, C) at an image size: out = x / gain * scale + offset. Cached per size, since
        resizing the grid costs as much as the correction itself and a worker corrects many images of one size."""
        import cv2

        cache = self.__dict__.setdefault("_maps", {})
        if (w, h) not in cache:
            mean = cv2.resize(self.mean, (w, h), interpolation=cv2.INTER_LINEAR)
            std = cv2.resize(self.std, (w, h), interpolation=cv2.INTER_LINEAR)
            if mean.ndim == 2:
                mean, std = mean[..., None], std[..., None]
            scale = (self.target_std / std).astype(np.float32)
            offset = (self.target_mean - mean * scale).astype(np.float32)
            cache.clear()  # one size at a time is what workers use; keep memory bounded
            cache[(w, h)] = (scale, offset)
        return cache[(w, h)]

    def apply(self, image: np.ndarray, altitude_m: float | None = None,
              range_grid: np.ndarray | None = None) -> np.ndarray:
        """Correct one image (float in [0, 1], or uint8/uint16 taken as their full range; any resolution with the
        fitted aspect ratio) -> float32 in [0, 1].

        range_grid: the range-aware model's per-cell ranges of this image (`range_grid`); cells without one, or
            all when None, fall back to the flat seabed at altitude_m (module docstring). The altitude model
            ignores it."""
        if self.range_coef is not None:
            return self._apply_range(image, altitude_m, range_grid)
        img = np.asarray(image)
        # integer images are scaled to [0, 1] in the same multiply as the gain: one pass fewer over the image
        full = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype)
        if full is None:
            img, full = img.astype(np.float32, copy=False), 1.0
        grey_in = img.ndim == 2
        c = 1 if grey_in else img.shape[2]
        if c != self.n_channels:
            raise ValueError(f"ColourModel has {self.n_channels} channels, image has {c}")
        h, w = img.shape[:2]
        scale, offset = self._affine_maps(w, h)
        x = img[..., None] if grey_in else img
        # target_mean + target_std * (x / g - mean) / std, as one multiply-add on cached maps; the per-channel
        # factor is tiled along whole rows (numpy's inner loop over a last axis of 3 costs several multiplies)
        k = np.tile((1.0 / (full * self.gain(altitude_m))).astype(np.float32), w)
        out = np.multiply(x.reshape(h, -1), k, dtype=np.float32).reshape(x.shape)
        out *= scale
        out += offset
        np.clip(out, 0.0, 1.0, out=out)
        return out[..., 0] if grey_in else out

    def _apply_range(self, image: np.ndarray, altitude_m: float | None, range_grid: np.ndarray | None) -> np.ndarray:
        import cv2

        img = np.asarray(image)
        full = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype, 1.0)
        grey_in = img.ndim == 2
        c = 1 if grey_in else img.shape[2]
        if c != self.n_channels:
            raise ValueError(f"ColourModel has {self.n_channels} channels, image has {c}")
        h, w = img.shape[:2]
        # the gain is smooth: made on the grid in the log domain, then resized (cell centres onto pixel centres)
        log_gain = (np.log(self.target_mean / full) - self.log_lighting(range_grid, altitude_m)).astype(np.float32)
        gain = np.exp(cv2.resize(log_gain, (w, h), interpolation=cv2.INTER_LINEAR))
        gain = gain.reshape(h, w, c)
        x = img[..., None] if grey_in else img
        out = np.multiply(x, gain, dtype=np.float32)
        np.clip(out, 0.0, 1.0, out=out)
        return out[..., 0] if grey_in else out

    def save(self, path: str | Path) -> None:
        """Write the model as .npz, atomically."""
        from core.atomic import atomic_path

        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, mean=self.mean, std=self.std, log_gain=self.log_gain, atten_per_m=self.atten_per_m,
                         ref_altitude_m=self.ref_altitude_m, image_shape=np.asarray(self.image_shape),
                         target_mean=self.target_mean, target_std=self.target_std, n_images=self.n_images,
                         **({} if self.range_coef is None else {
                             "range_coef": self.range_coef, "range_ref_m": self.range_ref_m,
                             "range_lo_m": self.range_lo_m, "range_hi_m": self.range_hi_m,
                             "ray_scale": self.ray_scale}))

    @classmethod
    def load(cls, path: str | Path) -> "ColourModel":
        from core.errors import SensorDataError

        try:
            with np.load(path) as z:
                rng = {}
                if "range_coef" in z.files:
                    rng = {"range_coef": z["range_coef"], "range_ref_m": float(z["range_ref_m"]),
                           "range_lo_m": z["range_lo_m"], "range_hi_m": z["range_hi_m"], "ray_scale": z["ray_scale"]}
                return cls(z["mean"], z["std"], z["log_gain"], z["atten_per_m"], float(z["ref_altitude_m"]),
                           tuple(int(v) for v in z["image_shape"]), float(z["target_mean"]),
                           float(z["target_std"]), int(z["n_images"]), **rng)
        except (OSError, KeyError, ValueError) as e:
            raise SensorDataError(f"{path}: not a colour model .npz ({e})") from e


def _resize_grid(grid: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A (h, w) grid of values (NaN: unknown) at another grid size; NaN stays NaN where it dominates."""
    import cv2

    if grid.shape == tuple(shape):
        return grid
    gh, gw = shape
    known = np.isfinite(grid)
    val = cv2.resize(np.where(known, grid, 0.0).astype(np.float32), (gw, gh), interpolation=cv2.INTER_AREA)
    wt = cv2.resize(known.astype(np.float32), (gw, gh), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wt > 0.5, val / np.maximum(wt, 1e-6), np.nan).astype(float)
