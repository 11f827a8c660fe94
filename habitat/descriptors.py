"""Image descriptors for habitat classification: RootSIFT for the visual words, and a fixed-length vector of colour
and texture statistics of the whole image (the descriptors of the benthic literature; docs/habitat.md).

The statistics vector is a concatenation of blocks (STATISTICS_BLOCKS, names from `statistics_names`):

=================  ======  =====================================================================================
block              length  what
=================  ======  =====================================================================================
lab_moments        6       mean and standard deviation of CIE L*a*b* (L/100, a/128, b/128): brightness and colour
lab_histograms     24      8-bin histograms of L (0..100), a and b (-48..48, outer bins open), as fractions
lbp_r1, lbp_r2     10, 10  rotation-invariant uniform LBP (8 neighbours, radius 1 and 2 px) code histograms
gradient           10      8-bin histogram of unsigned gradient orientation weighted by magnitude (fractions),
                           then the mean and standard deviation of the gradient magnitude (grey levels per px)
gabor              12      mean amplitude of a Gabor bank: 4 orientations x 3 scales (wavelength 4, 8, 16 px)
=================  ======  =====================================================================================

Colour is measured in L*a*b* because its distances follow perceived colour differences and it separates brightness
(which the light cone and the altitude change) from chroma; the texture blocks are computed on the grey image.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

STATISTICS_BLOCKS: tuple[tuple[str, int], ...] = (
    ("lab_moments", 6), ("lab_histograms", 24), ("lbp_r1", 10), ("lbp_r2", 10), ("gradient", 10), ("gabor", 12),
)
"""(name, length) of each block of `image_statistics`, in order."""
STATISTICS_LENGTH = sum(n for _, n in STATISTICS_BLOCKS)
"""Length of the `image_statistics` vector."""

MIN_IMAGE_PX = 32
"""Shortest image side `image_statistics` accepts (the coarsest Gabor scale works on a quarter-size image)."""

_HIST_BINS = 8
_AB_RANGE = 48.0  # a*, b* of seafloor images stay well inside +-48; outer bins take the rest
_LBP_POINTS = 8
_LBP_RADII = (1, 2)
_ORIENTATION_BINS = 8
_GABOR_THETAS = 4
_GABOR_LEVELS = 3  # wavelength 4 px on the image, its half and its quarter: 4, 8 and 16 px on the image
_GABOR_WAVELENGTH_PX = 4.0


def statistics_names() -> list[str]:
    """Names of the STATISTICS_LENGTH columns of `image_statistics`, e.g. "lab_moments.L_mean", "gabor.l8_t45"."""
    names = [f"lab_moments.{c}_{m}" for m in ("mean", "std") for c in "Lab"]
    names += [f"lab_histograms.{c}{i}" for c in "Lab" for i in range(_HIST_BINS)]
    for r in _LBP_RADII:
        names += [f"lbp_r{r}.u{i}" for i in range(_LBP_POINTS + 1)] + [f"lbp_r{r}.non_uniform"]
    names += [f"gradient.o{round(i * 180 / _ORIENTATION_BINS)}" for i in range(_ORIENTATION_BINS)]
    names += ["gradient.magnitude_mean", "gradient.magnitude_std"]
    names += [f"gabor.l{round(_GABOR_WAVELENGTH_PX * 2 ** lv)}_t{round(t * 180 / _GABOR_THETAS)}"
              for lv in range(_GABOR_LEVELS) for t in range(_GABOR_THETAS)]
    return names


def _to_rgb01(image: np.ndarray) -> np.ndarray:
    """uint8 / uint16 / float [0, 1] image, RGB or grey -> float32 RGB in [0, 1]."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.dtype == np.uint8:
        out = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        out = img.astype(np.float32) / 65535.0
    elif np.issubdtype(img.dtype, np.floating) or np.issubdtype(img.dtype, np.integer) or img.dtype == bool:
        out = np.clip(img.astype(np.float32), 0.0, 1.0)
    else:
        raise ValueError(f"image dtype must be uint8, uint16 or float in [0, 1], got {img.dtype}")
    return np.ascontiguousarray(out)


def _fractions(values: np.ndarray, bins: int, lo: float, hi: float) -> np.ndarray:
    idx = np.clip(((values - lo) * (bins / (hi - lo))).astype(np.int64), 0, bins - 1)
    return np.bincount(idx.ravel(), minlength=bins).astype(np.float64) / max(values.size, 1)


def _lbp_riu2(grey: np.ndarray, radius: int, points: int = _LBP_POINTS) -> np.ndarray:
    """Histogram (fractions) of rotation-invariant uniform LBP codes (Ojala et al. 2002): codes 0..P count the
    neighbours at least as bright as the centre for patterns with at most two 0/1 transitions; P + 1 takes the rest."""
    import cv2

    h, w = grey.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    ones = np.zeros((h, w), dtype=np.uint8)
    transitions = np.zeros((h, w), dtype=np.uint8)
    first = previous = None
    for p in range(points):
        angle = 2.0 * np.pi * p / points
        dx, dy = radius * np.cos(angle), -radius * np.sin(angle)
        # Bilinear samples on the circle; offsets on the pixel grid (0, 90, 180, 270 deg) are sampled exactly
        neighbour = cv2.remap(grey, xs + np.float32(dx), ys + np.float32(dy), cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REFLECT)
        bit = (neighbour >= grey).view(np.uint8)
        ones += bit
        if previous is None:
            first = bit
        else:
            transitions += bit != previous
        previous = bit
    transitions += previous != first  # the circle closes
    codes = np.where(transitions <= 2, ones, np.uint8(points + 1))
    return np.bincount(codes.ravel(), minlength=points + 2).astype(np.float64) / codes.size


def _gradient(grey: np.ndarray) -> np.ndarray:
    """Magnitude-weighted histogram of unsigned gradient orientation, then mean and std of the magnitude."""
    import cv2

    # Sobel's 3x3 kernel sums to 8 times the central difference per pixel
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT) / 8.0
    magnitude, angle_deg = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    magnitude = magnitude.astype(np.float64)
    orientation = np.mod(angle_deg, 180.0)  # unsigned: a bright-dark edge and a dark-bright one alike
    idx = np.minimum((orientation * (_ORIENTATION_BINS / 180.0)).astype(np.int64), _ORIENTATION_BINS - 1)
    hist = np.bincount(idx.ravel(), weights=magnitude.ravel(), minlength=_ORIENTATION_BINS)
    total = hist.sum()
    hist = hist / total if total > 0 else hist
    return np.concatenate([hist, [magnitude.mean(), magnitude.std()]])


@lru_cache(maxsize=1)
def _gabor_kernels() -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(even, odd) zero-mean Gabor kernels, one pair per orientation, at wavelength _GABOR_WAVELENGTH_PX with a
    one-octave bandwidth (sigma = 0.56 wavelength), scaled so a matched grating of unit amplitude answers about 1."""
    import cv2

    lam = _GABOR_WAVELENGTH_PX
    sigma = 0.56 * lam
    size = 2 * int(np.ceil(3 * sigma)) + 1
    out = []
    for t in range(_GABOR_THETAS):
        theta = np.pi * t / _GABOR_THETAS
        pair = []
        for psi in (0.0, np.pi / 2):
            k = cv2.getGaborKernel((size, size), sigma, theta, lam, 0.5, psi, ktype=cv2.CV_64F)
            k -= k.mean()  # zero DC: a brighter image must not look more textured
            pair.append(k)
        norm = 0.5 * np.abs(pair[0]).sum()
        out.append(((pair[0] / norm).astype(np.float32), (pair[1] / norm).astype(np.float32)))
    return tuple(out)


def _gabor(grey: np.ndarray) -> np.ndarray:
    """Mean Gabor amplitude per (scale, orientation); coarser scales filter a Gaussian pyramid (the same kernel on a
    half-size image is the bank's next octave, and costs a quarter)."""
    import cv2

    kernels = _gabor_kernels()
    out = []
    level = grey
    for lv in range(_GABOR_LEVELS):
        if lv:
            level = cv2.pyrDown(level)
        for even, odd in kernels:
            re = cv2.filter2D(level, cv2.CV_32F, even, borderType=cv2.BORDER_REFLECT)
            im = cv2.filter2D(level, cv2.CV_32F, odd, borderType=cv2.BORDER_REFLECT)
            out.append(float(cv2.magnitude(re, im).mean()))
    return np.asarray(out)


def image_statistics(image: np.ndarray, *, max_px: int | None = None) -> np.ndarray:
    """Colour and texture statistics of one image (the block table in the module docstring).

    Args:
        image: (H, W, 3) RGB or (H, W) grey; uint8, uint16 or float in [0, 1]; both sides >= MIN_IMAGE_PX. The
            caller resizes it to the dive's `habitat.image_max_px` (the texture blocks measure spatial scales in
            pixels); `max_px` does that here when given (long side, INTER_AREA).
    Returns:
        (STATISTICS_LENGTH,) float64.
    """
    import cv2

    img = np.asarray(image)
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"image must have shape (H, W, 3) or (H, W), got {img.shape}")
    rgb = _to_rgb01(img)
    if max_px is not None:
        h, w = rgb.shape[:2]
        scale = max_px / float(max(h, w))
        if scale < 1.0:
            rgb = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    if min(rgb.shape[:2]) < MIN_IMAGE_PX:
        raise ValueError(f"image must be at least {MIN_IMAGE_PX} px on each side, got {rgb.shape[:2]}")

    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab)  # float input: L 0..100, a and b about -127..127
    mean, std = cv2.meanStdDev(lab)
    moments = np.concatenate([mean.ravel(), std.ravel()]) / np.array([100.0, 128.0, 128.0] * 2)
    histograms = np.concatenate([_fractions(lab[..., 0], _HIST_BINS, 0.0, 100.0),
                                 _fractions(lab[..., 1], _HIST_BINS, -_AB_RANGE, _AB_RANGE),
                                 _fractions(lab[..., 2], _HIST_BINS, -_AB_RANGE, _AB_RANGE)])

    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    lbp = [_lbp_riu2(grey, r) for r in _LBP_RADII]
    out = np.concatenate([moments, histograms, *lbp, _gradient(grey), _gabor(grey)])
    return out


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """SIFT -> RootSIFT (Arandjelovic and Zisserman 2012): L1-normalise each descriptor and take the element-wise
    square root, so that Euclidean distance between RootSIFTs is the Hellinger kernel distance between the SIFT
    histograms (less dominated by a few large bins). Rows are non-negative with unit L2 norm (all-zero rows stay 0).

    Args:
        descriptors: (N, 128) SIFT descriptors (float or uint8).
    Returns:
        (N, 128) float32.
    """
    d = np.asarray(descriptors)
    if d.ndim != 2 or d.shape[1] != 128:
        raise ValueError(f"descriptors must have shape (N, 128), got {d.shape}")
    d = np.abs(d.astype(np.float32))
    l1 = d.sum(axis=1, keepdims=True)
    return np.sqrt(d / np.maximum(l1, np.float32(1e-12))).astype(np.float32)
