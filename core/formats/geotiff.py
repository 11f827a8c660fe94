"""GeoTIFF rasters (rasterio): whole-raster writes, tile-by-tile assembly into a Cloud-Optimised GeoTIFF, and reads.

Writers:
* `write_geotiff`: a small raster in one go (the simulator's truth maps), deflate-compressed, strip layout.
* `write_class_geotiff`: a uint8 class raster (habitat maps) with a colour table and its class names, so GIS tools
  show the classes in their colours without styling.
* `assembly_geotiff` + `write_window` + `copy_to_cog`: a map too large for memory (orthomosaic, bathymetry), written
  window by window into an uncompressed tiled GTiff, then copied to a COG (deflate, average overviews) on every core.
Readers:
* `read_geotiff`: every band with its georeference; `open_geotiff` for windowed (`window`) or resampled
  (`read_resampled`) reads of a large map; `pixel_centres` maps (row, col) to CRS coordinates.
Every writer makes its file atomically (core.atomic).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from core.atomic import atomic_path
from core.errors import SensorDataError


def _crs(crs: int | str):
    """A rasterio CRS from an EPSG code or a PROJ string / WKT."""
    from rasterio.crs import CRS

    return CRS.from_epsg(crs) if isinstance(crs, int) else CRS.from_user_input(crs)


def write_geotiff(path: str | os.PathLike, bands: np.ndarray, crs: int | str, transform, *,
                  tags: dict[str, str] | None = None, photometric: str | None = None) -> None:
    """Write (C, h, w) or (h, w) `bands` as a deflate-compressed GeoTIFF.

    Args:
        crs: an EPSG code, or a PROJ string or WKT (the dive's local transverse Mercator).
        transform: the affine pixel -> CRS transform (rasterio.transform.from_origin).
        tags: dataset tags, written in their order.
        photometric: e.g. "RGB" for three uint8 colour bands.
    """
    import rasterio

    data = np.asarray(bands)
    data = data[None] if data.ndim == 2 else data
    extra = {} if photometric is None else {"photometric": photometric}
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", height=data.shape[1], width=data.shape[2], count=data.shape[0],
                           dtype=data.dtype.name, crs=_crs(crs), transform=transform, compress="deflate",
                           **extra) as ds:
            ds.write(data)
            if tags:
                ds.update_tags(**tags)


CLASS_NODATA = 255
"""The no-data value of a class raster (cells no image covers)."""


def write_class_geotiff(path: str | os.PathLike, classes: np.ndarray, crs: int | str, transform,
                        class_names: Sequence[str], colours: Sequence[tuple[int, int, int]], *,
                        tags: dict[str, str] | None = None) -> None:
    """Write an (h, w) uint8 class raster (CLASS_NODATA where no class) as a paletted, deflate-compressed GeoTIFF.

    The colour table gives class k the colour colours[k] (no data: transparent), so QGIS and GDAL show it as is; the
    class names go into the GDAL metadata, as dataset tags `class_<k>` and `classes` ("0=sand,1=reef"), the form
    the simulator's truth habitat.tif uses.

    Args:
        classes: (h, w) class indices 0..len(class_names)-1, or CLASS_NODATA.
        crs: an EPSG code, or a PROJ string or WKT.
        transform: the affine pixel -> CRS transform.
        colours: (r, g, b) 0..255 of each class, at least as many as class_names.
    """
    import rasterio

    data = np.asarray(classes)
    if data.ndim != 2 or data.dtype != np.uint8:
        raise ValueError(f"classes must be an (h, w) uint8 array, got {data.shape} {data.dtype}")
    if len(class_names) >= CLASS_NODATA or len(colours) < len(class_names):
        raise ValueError(f"{len(class_names)} classes with {len(colours)} colours: need a colour per class and "
                         f"fewer than {CLASS_NODATA} classes")
    bad = (data != CLASS_NODATA) & (data >= len(class_names))
    if bad.any():
        raise ValueError(f"class index {int(data[bad].max())} but only {len(class_names)} class names")
    cmap = {k: (0, 0, 0, 0) for k in range(256)}
    cmap.update({k: (*(int(c) for c in colours[k]), 255) for k in range(len(class_names))})
    names = {f"class_{k}": str(n) for k, n in enumerate(class_names)}
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", height=data.shape[0], width=data.shape[1], count=1,
                           dtype="uint8", crs=_crs(crs), transform=transform, compress="deflate",
                           nodata=CLASS_NODATA) as ds:
            ds.write_colormap(1, cmap)  # before the pixels: it makes the band paletted
            ds.write(data, 1)
            ds.set_band_description(1, "class")
            ds.update_tags(classes=",".join(f"{k}={n}" for k, n in enumerate(class_names)), **names,
                           **(tags or {}))


def class_names_of(tags: dict[str, str]) -> list[str]:
    """The class names of a class raster's tags (`classes` = "0=sand,1=rubble"), by index; [] without them."""
    pairs = [p.split("=", 1) for p in tags.get("classes", "").split(",") if "=" in p]
    try:
        by_index = {int(k): v.strip() for k, v in pairs}
    except ValueError:
        return []
    return [by_index.get(k, "") for k in range(max(by_index) + 1)] if by_index else []


@contextlib.contextmanager
def assembly_geotiff(path: str | os.PathLike, *, width: int, height: int, count: int, dtype: str, epsg: int,
                     transform, nodata: float | None = None, descriptions: Sequence[str] = ()) -> Iterator:
    """An uncompressed tiled (256 px) GTiff open for `write_window`, to be copied into a COG (`copy_to_cog`).

    The band descriptions are set once every window is written. The file is scratch: not atomic, and the caller
    removes it after the copy."""
    import rasterio
    from rasterio.crs import CRS

    extra = {} if nodata is None else {"nodata": nodata}
    with rasterio.open(path, "w", width=width, height=height, count=count, dtype=dtype, transform=transform,
                       driver="GTiff", crs=CRS.from_epsg(epsg), tiled=True, blockxsize=256, blockysize=256,
                       **extra) as ds:
        yield ds
        for i, d in enumerate(descriptions, 1):
            ds.set_band_description(i, d)


def write_window(ds, bands: np.ndarray, col0: int, row0: int) -> None:
    """Write (C, h, w) `bands` at pixel (row0, col0) of a raster open for writing (`assembly_geotiff`)."""
    from rasterio.windows import Window

    ds.write(bands, window=Window(col0, row0, bands.shape[2], bands.shape[1]))


def copy_to_cog(src: str | os.PathLike, path: str | os.PathLike) -> None:
    """Copy a GeoTIFF into a Cloud-Optimised GeoTIFF at `path` (deflate, average overviews), atomically; the
    compression runs on every core and gives the same bytes as one thread."""
    from rasterio.shutil import copy as rio_copy

    with atomic_path(path) as tmp:
        rio_copy(str(src), str(tmp), driver="COG", compress="DEFLATE", overview_resampling="average",
                 num_threads="ALL_CPUS")


@dataclass
class GeoRaster:
    """Every band of a GeoTIFF with its georeference."""

    bands: np.ndarray  # (C, h, w)
    transform: object  # affine pixel -> CRS (rasterio's Affine)
    crs: object  # rasterio CRS, or None
    nodata: float | None
    descriptions: list[str | None] = field(default_factory=list)
    tags: dict[str, str] = field(default_factory=dict)


def open_geotiff(path: str | os.PathLike):
    """A rasterio dataset open for reading (windowed or resampled reads of a large map); use it as a context."""
    import rasterio

    try:
        return rasterio.open(path)
    except (rasterio.errors.RasterioIOError, OSError) as e:
        raise SensorDataError(f"{path}: not a readable GeoTIFF ({e})") from None


def window(col0: int, row0: int, width: int, height: int):
    """The pixel window (col0, row0, width, height) of a dataset from `open_geotiff`, for `ds.read(..., window=)`
    and `ds.window_transform`."""
    from rasterio.windows import Window

    return Window(col0, row0, width, height)


def read_resampled(ds, bands: int | list[int], shape: tuple[int, int], method: str = "average") -> np.ndarray:
    """Band(s) (1-based) of a dataset from `open_geotiff` resampled to `shape` (h, w) by `method` (a rasterio
    Resampling name: "average", "nearest", ...); (h, w) for one band, (C, h, w) for a list."""
    from rasterio.enums import Resampling

    out_shape = shape if isinstance(bands, int) else (len(bands), *shape)
    return ds.read(bands, out_shape=out_shape, resampling=Resampling[method])


def read_geotiff(path: str | os.PathLike) -> GeoRaster:
    """Every band of a GeoTIFF, its transform, CRS, nodata value, band descriptions and tags."""
    with open_geotiff(path) as ds:
        return GeoRaster(ds.read(), ds.transform, ds.crs, ds.nodata, list(ds.descriptions), dict(ds.tags()))


def pixel_centres(transform, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CRS (x, y) of the centres of pixels (rows, cols), flat arrays."""
    import rasterio.transform

    xs, ys = rasterio.transform.xy(transform, np.ravel(rows), np.ravel(cols), offset="center")
    return np.asarray(xs, float), np.asarray(ys, float)
