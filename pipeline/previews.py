"""Small PNG previews of the map products for the dive report (matplotlib, Agg; no display needed)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from core.atomic import atomic_path
from core.formats.geotiff import open_geotiff, read_geotiff, read_resampled


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _extent_m(transform, width: int, height: int) -> tuple[float, float, float, float]:
    """Raster extent in metres relative to its own top-left corner (east, north axes)."""
    w = width * transform.a
    h = height * -transform.e
    return (0.0, w, 0.0, h)


def _save(fig, path: str | os.PathLike) -> str:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    _plt().close(fig)
    return str(path)


def ortho_preview(ortho_tif: Path, out_png: Path, max_px: int = 1100) -> str:
    plt = _plt()
    with open_geotiff(ortho_tif) as ds:
        f = max(1, int(np.ceil(max(ds.width, ds.height) / max_px)))
        shape = (max(1, ds.height // f), max(1, ds.width // f))
        rgb = read_resampled(ds, [1, 2, 3], shape, "average")
        alpha = read_resampled(ds, 4, shape, "nearest") if ds.count >= 4 else None
        extent = _extent_m(ds.transform, ds.width, ds.height)
        crs = ds.crs.to_string() if ds.crs else "no CRS"
        res = ds.transform.a
    img = np.moveaxis(rgb, 0, -1).astype(float) / 255.0
    if alpha is not None:
        img = np.dstack([img, alpha.astype(float) / 255.0])
    fig, ax = plt.subplots(figsize=(7, 7 * shape[0] / max(shape[1], 1)))
    ax.imshow(img, extent=extent)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"orthomosaic, {res * 100:.1f} cm/px, {crs}")
    return _save(fig, out_png)


def bathymetry_preview(bathy_tif: Path, out_png: Path) -> str:
    plt = _plt()
    raster = read_geotiff(bathy_tif)
    bands = raster.bands.astype(float)
    names = raster.descriptions
    extent = _extent_m(raster.transform, bands.shape[2], bands.shape[1])
    res = raster.transform.a
    if raster.nodata is not None and not np.isnan(raster.nodata):
        bands[bands == raster.nodata] = np.nan
    depth = bands[0]
    dy, dx = np.gradient(np.nan_to_num(depth, nan=np.nanmean(depth) if np.isfinite(depth).any() else 0), res)
    # Hillshade lit from the north-west, so relief reads as the model looks.
    slope = np.arctan(np.hypot(dx, dy))
    aspect = np.arctan2(-dx, dy)
    shade = np.cos(np.radians(45)) * np.cos(slope) + np.sin(np.radians(45)) * np.sin(slope) * np.cos(
        np.radians(315) - aspect)
    n = len(bands)
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 4.5))
    axes = np.atleast_1d(axes)
    im = axes[0].imshow(depth, extent=extent, cmap="viridis_r")
    axes[0].imshow(np.where(np.isfinite(depth), shade, np.nan), extent=extent, cmap="gray", alpha=0.35)
    fig.colorbar(im, ax=axes[0], label="depth (m)")
    axes[0].set_title("bathymetry (hillshaded)")
    for k in range(1, n):
        im = axes[k].imshow(bands[k], extent=extent, cmap="magma" if k == 1 else "Blues")
        label = names[k] if names[k] else f"band {k + 1}"
        fig.colorbar(im, ax=axes[k], label=label)
        axes[k].set_title(label)
    for ax in axes:
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
    return _save(fig, out_png)
