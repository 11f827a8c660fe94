"""Write the browser viewer into a products folder: the page and its bundle, manifest.json, and the map layers as PNG.

The page (viewer/static: index.html, viewer.css and viewer.js, which esbuild bundles from viewer/web at install time)
reads only files named by manifest.json, relative to itself, so any static web server of the products folder shows
it. GeoTIFFs are not browser images: each map is reprojected (rasterio.warp) onto one north-up grid of the dive's
local frame and written as a PNG, the grid's bounds in local north/east metres in the manifest. The tracks, the
pairs' footprints and the height field that the layers are draped on are small JSON arrays in the same frame (NED
of the dive origin, m).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from core.atomic import atomic_path, atomic_write_text
from core.errors import StageError
from core.geo import LocalFrame

logger = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
STATIC_FILES = ("index.html", "viewer.css", "viewer.js")
MAX_LAYER_PX = 4096
"""Longest side of a layer PNG: WebGL's texture size limit on most graphics cards."""
MAX_SURFACE_SAMPLES = 160
"""Longest side of the height field that the layers are draped on (its vertices are in the manifest)."""
MAX_TRACK_POINTS = 5000
THUMBNAIL_PX = 256
"""Width of the left images' thumbnails under viewer/images/."""
TRACK_STYLE = {"dead_reckoning": ("Dead reckoning", "#ff9f1c", True), "slam": ("SLAM", "#2ec4ff", True),
               "slam_initial": ("SLAM (initial)", "#b07cff", False),
               "slam_pose_graph": ("SLAM (pose graph)", "#7cffb0", False)}
"""Trajectory name -> (title, colour, shown at first)."""


@dataclass
class ViewerInputs:
    """The products the viewer shows; every path but the tileset may be None (or missing) and is then left out."""

    products: Path
    """The products folder: every path the manifest names is relative to out_dir, inside it."""
    tileset: Path
    frame: LocalFrame
    name: str = ""
    crs_json: Path | None = None
    orthomosaic: Path | None = None
    bathymetry: Path | None = None
    class_map: Path | None = None
    cluster_map: Path | None = None
    tracks: dict[str, Path] = field(default_factory=dict)
    """Trajectory name -> its TUM file (local NED)."""
    pairs_index: Path | None = None
    images: dict[str, Path] = field(default_factory=dict)
    """Pair stem -> its left image, for the thumbnails a picked point shows (none: names and times only)."""
    bayer: str | None = None
    """The left camera's Bayer pattern (stereo.preprocess.load_raw_image), None for demosaiced images."""
    levels: object = None
    """The cameras' black and white levels (stereo.preprocess.Levels), or None."""


def bundle_missing() -> str | None:
    """Why the page's bundle cannot be copied, or None when viewer/static holds every file."""
    missing = [f for f in STATIC_FILES if not (STATIC / f).is_file()]
    if not missing:
        return None
    return (f"{STATIC}: missing {', '.join(missing)}; build the viewer with scripts/bootstrap.sh (or "
            "`npm ci && npm run build` in viewer/web)")


def write_viewer(inp: ViewerInputs, out_dir: Path) -> dict:
    """Write index.html, the bundle, manifest.json and layers/*.png into out_dir; returns a summary with what was
    left out and why."""
    if why := bundle_missing():
        raise StageError(why)
    if not inp.tileset.is_file():
        raise StageError(f"{inp.tileset}: no tileset (run the lod stage first)")
    # every path the page reads is relative: the viewer and the tiles must lie in the products folder for a copy of
    # it to show the same
    for path in (out_dir, inp.tileset):
        if not path.resolve().is_relative_to(inp.products.resolve()):
            raise StageError(f"{path}: outside the products folder {inp.products}; the viewer reads only from there")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "layers").mkdir(exist_ok=True)
    left_out: dict[str, str] = {}

    tileset = json.loads(inp.tileset.read_text(encoding="utf-8"))
    box = tileset["root"]["boundingVolume"]["box"]  # local ENU: centre, then half-axes
    bounds_ne = [box[1] - box[7], box[0] - box[3], box[1] + box[7], box[0] + box[3]]
    manifest: dict = {
        "version": 1,
        "name": inp.name,
        "tileset": _rel(inp.tileset, out_dir),
        "frame": _frame(inp),
        "bounds_ne": [round(float(v), 4) for v in bounds_ne],
        "depth_m": round(-float(box[2]), 4),
        "layers": [],
        "surface": None,
        "tracks": [],
        "pairs": [],
    }

    grid = None
    if inp.orthomosaic and inp.orthomosaic.is_file():
        grid = _grid(inp.orthomosaic, inp.frame)
        rgba = _reproject(inp.orthomosaic, grid, "bilinear", bands=4)
        _write_png(out_dir / "layers" / "orthomosaic.png", rgba)
        manifest["layers"].append({"name": "orthomosaic", "title": "Orthomosaic", "image": "layers/orthomosaic.png",
                                   "bounds_ne": grid.bounds_ne, "resolution_m": grid.res_m})
    else:
        left_out["orthomosaic"] = "no orthomosaic (run the ortho stage)"

    if inp.bathymetry and inp.bathymetry.is_file():
        if grid is None:
            grid = _grid(inp.bathymetry, inp.frame)
        depth = _reproject(inp.bathymetry, grid, "bilinear", bands=1)[0]
        layer, legend = _depth_colours(depth)
        _write_png(out_dir / "layers" / "bathymetry.png", layer)
        manifest["layers"].append({"name": "bathymetry", "title": "Bathymetry (depth)", "image": "layers/bathymetry.png",
                                   "bounds_ne": grid.bounds_ne, "resolution_m": grid.res_m, "legend": legend})
        manifest["surface"] = _surface(inp.bathymetry, grid, inp.frame)
    else:
        left_out["bathymetry"] = "no bathymetry (run the ortho stage)"

    for key, title in (("class_map", "Habitat classes"), ("cluster_map", "Habitat clusters")):
        path = getattr(inp, key)
        if not (path and path.is_file()):
            left_out[key] = "not made for this dive" if key == "class_map" else "no habitat clusters"
            continue
        if grid is None:
            grid = _grid(path, inp.frame)
        rgba, classes = _class_colours(path, grid)
        _write_png(out_dir / "layers" / f"{key}.png", rgba)
        manifest["layers"].append({"name": key, "title": title, "image": f"layers/{key}.png", "nearest": True,
                                   "bounds_ne": grid.bounds_ne, "resolution_m": grid.res_m,
                                   "legend": {"classes": classes}})

    if manifest["surface"] is None and grid is not None:
        # no bathymetry: drape the layers flat at the model's depth
        manifest["surface"] = {"rows": 2, "cols": 2, "bounds_ne": grid.bounds_ne, "depth_m": [None] * 4,
                               "fill_depth_m": manifest["depth_m"], "lift_m": 0.0}

    for name, path in inp.tracks.items():
        if not path.is_file():
            left_out[f"track {name}"] = f"{path}: missing"
            continue
        title, colour, visible = TRACK_STYLE.get(name, (name, "#ffffff", False))
        manifest["tracks"].append({"name": name, "title": title, "colour": colour, "visible": visible,
                                   "ned": _track(path)})

    if inp.pairs_index and inp.pairs_index.is_file():
        manifest["pairs"] = _pairs(inp.pairs_index)
        if inp.images:
            failed = _thumbnails(manifest["pairs"], inp, out_dir / "images")
            if failed:
                left_out["thumbnails"] = (f"{len(failed)} of {len(manifest['pairs'])} images unreadable (first: "
                                          f"{failed[0]})")
    else:
        left_out["pairs"] = "no pairs index (run the pair_meshes stage): a picked point lists no images"

    atomic_write_text(out_dir / "manifest.json", json.dumps(manifest, separators=(",", ":")) + "\n")
    for f in STATIC_FILES:
        with atomic_path(out_dir / f) as tmp:
            shutil.copyfile(STATIC / f, tmp)
    return {"layers": [layer["name"] for layer in manifest["layers"]],
            "tracks": [t["name"] for t in manifest["tracks"]], "n_pairs": len(manifest["pairs"]),
            "left_out": left_out}


def _rel(path: Path, out_dir: Path) -> str:
    return Path(os.path.relpath(path.resolve(), out_dir.resolve())).as_posix()


def _frame(inp: ViewerInputs) -> dict:
    """The local frame (its PROJ string, for lat/lon) and the projected CRS of the products (model.crs.json)."""
    from pyproj import CRS

    frame = {"origin_lat_deg": inp.frame.origin_lat_deg, "origin_lon_deg": inp.frame.origin_lon_deg,
             "proj4": inp.frame.proj4}
    epsg = inp.frame.utm_epsg()
    if inp.crs_json and inp.crs_json.is_file():
        side = json.loads(inp.crs_json.read_text(encoding="utf-8"))
        crs = str(side.get("crs", ""))
        if not crs.upper().startswith("EPSG:"):
            raise StageError(f"{inp.crs_json}: crs {crs!r}; expected 'EPSG:<code>'")
        epsg = int(crs.split(":", 1)[1])
    crs = CRS.from_epsg(epsg)
    with warnings.catch_warnings():  # PROJ warns that a PROJ string may lose datum details: proj4js reads no other
        warnings.simplefilter("ignore", UserWarning)
        proj = crs.to_proj4()
    frame.update({"crs_epsg": epsg, "crs_name": f"{crs.name} (EPSG:{epsg})", "crs_proj4": proj})
    return frame


@dataclass(frozen=True)
class Grid:
    """A north-up raster grid of the local frame: x east, y north (m)."""

    crs: str
    transform: object
    width: int
    height: int
    res_m: float

    @property
    def bounds_ne(self) -> list[float]:
        t = self.transform
        e0, n1 = t.c, t.f
        e1, n0 = e0 + self.width * t.a, n1 + self.height * t.e
        return [round(float(v), 4) for v in (n0, e0, n1, e1)]


def _grid(path: Path, frame: LocalFrame, max_px: int = MAX_LAYER_PX) -> Grid:
    import rasterio
    from rasterio.warp import calculate_default_transform

    with rasterio.open(path) as src:
        res = abs(src.res[0])
        transform, w, h = calculate_default_transform(src.crs, frame.proj4, src.width, src.height, *src.bounds,
                                                      resolution=res)
    scale = max(w, h) / max_px
    if scale > 1:
        res *= scale
        with rasterio.open(path) as src:
            transform, w, h = calculate_default_transform(src.crs, frame.proj4, src.width, src.height, *src.bounds,
                                                          resolution=res)
    return Grid(frame.proj4, transform, int(w), int(h), float(res))


def _reproject(path: Path, grid: Grid, resampling: str, bands: int) -> np.ndarray:
    import rasterio
    from rasterio.warp import Resampling, reproject

    with rasterio.open(path) as src:
        if src.count < bands:
            raise StageError(f"{path}: {src.count} bands; expected at least {bands}")
        out = []
        for b in range(1, bands + 1):
            dst = np.full((grid.height, grid.width), np.nan if src.dtypes[b - 1].startswith("float") else 0,
                          dtype=src.dtypes[b - 1])
            reproject(rasterio.band(src, b), dst, dst_transform=grid.transform, dst_crs=grid.crs,
                      resampling=getattr(Resampling, resampling), src_nodata=src.nodata,
                      dst_nodata=np.nan if dst.dtype.kind == "f" else src.nodata)
            out.append(dst)
    return np.stack(out)


def _write_png(path: Path, bands: np.ndarray) -> None:
    """(C, H, W) uint8 bands (RGB or RGBA) as a PNG."""
    import cv2

    img = np.moveaxis(bands, 0, -1)
    bgr = img[..., [2, 1, 0, 3]] if img.shape[2] == 4 else img[..., ::-1]
    ok, data = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise StageError(f"{path}: PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.tobytes())


def _depth_colours(depth: np.ndarray) -> tuple[np.ndarray, dict]:
    """RGBA of a depth grid (viridis, shallow yellow to deep blue over its 2nd-98th percentiles) and its legend."""
    from matplotlib import colormaps

    cmap = colormaps["viridis_r"]
    ok = np.isfinite(depth)
    lo, hi = (np.percentile(depth[ok], [2, 98]) if ok.any() else (0.0, 1.0))
    hi = max(hi, lo + 1e-3)
    rgba = (cmap(np.clip((np.where(ok, depth, lo) - lo) / (hi - lo), 0, 1)) * 255).astype(np.uint8)
    rgba[..., 3] = np.where(ok, 255, 0)
    ramp = ["#%02x%02x%02x" % tuple(int(255 * c) for c in cmap(x)[:3]) for x in np.linspace(0, 1, 8)]
    return np.moveaxis(rgba, -1, 0), {"title": "Depth", "unit": "m", "min": float(lo), "max": float(hi),
                                      "ramp": ramp}


def _class_colours(path: Path, grid: Grid) -> tuple[np.ndarray, list[dict]]:
    """RGBA of a class map through its own colour table, and its classes (name, colour) from its tags."""
    import rasterio

    cls = _reproject(path, grid, "nearest", bands=1)[0]
    with rasterio.open(path) as src:
        nodata = int(src.nodata) if src.nodata is not None else 255
        tags = src.tags()
        try:
            table = src.colormap(1)
        except ValueError:
            table = {}
    lut = np.zeros((256, 4), np.uint8)
    for k, c in table.items():
        lut[k] = c
    lut[nodata] = 0
    rgba = lut[cls.astype(np.uint8)]
    present = sorted(set(np.unique(cls).tolist()) - {nodata})
    classes = [{"value": int(k), "name": tags.get(f"class_{k}", f"class {k}"),
                "colour": "#%02x%02x%02x" % tuple(int(v) for v in lut[k][:3])} for k in present]
    return np.moveaxis(rgba, -1, 0), classes


def _surface(bathymetry: Path, grid: Grid, frame: LocalFrame) -> dict:
    """The height field that the layers are draped on: the bathymetry at up to MAX_SURFACE_SAMPLES a side, at the
    corners of the layers' grid."""
    import rasterio
    from rasterio.warp import Resampling, reproject
    from rasterio.transform import from_bounds

    n0, e0, n1, e1 = grid.bounds_ne
    step = max((n1 - n0), (e1 - e0)) / (MAX_SURFACE_SAMPLES - 1)
    rows = max(2, int(round((n1 - n0) / step)) + 1)
    cols = max(2, int(round((e1 - e0) / step)) + 1)
    # sample at the grid's corners: pixel (r, c) of this raster is centred on vertex (r, c)
    dn, de = (n1 - n0) / (rows - 1), (e1 - e0) / (cols - 1)
    t = from_bounds(e0 - de / 2, n0 - dn / 2, e1 + de / 2, n1 + dn / 2, cols, rows)
    dst = np.full((rows, cols), np.nan, np.float32)
    with rasterio.open(bathymetry) as src:
        reproject(rasterio.band(src, 1), dst, dst_transform=t, dst_crs=frame.proj4, resampling=Resampling.average,
                  src_nodata=src.nodata, dst_nodata=np.nan)
    ok = np.isfinite(dst)
    fill = float(np.nanmedian(dst)) if ok.any() else 0.0
    return {"rows": rows, "cols": cols, "bounds_ne": [n0, e0, n1, e1], "fill_depth_m": round(fill, 4),
            "depth_m": [round(float(v), 4) if np.isfinite(v) else None for v in dst.ravel()],
            # a little above the bathymetry: the model's relief finer than the height field's samples stays under
            "lift_m": round(0.5 * step, 4)}


def _track(path: Path) -> list[list[float]]:
    from core.trajectory import read_tum

    xyz = read_tum(path).world_T_x[:, :3, 3]
    if len(xyz) > MAX_TRACK_POINTS:
        xyz = xyz[np.linspace(0, len(xyz) - 1, MAX_TRACK_POINTS).round().astype(int)]
    return np.round(xyz, 4).tolist()


def _thumbnails(pairs: list[dict], inp: ViewerInputs, folder: Path) -> list[str]:
    """Write images/<stem>.jpg for each pair that has a left image and set its "thumbnail"; returns why each
    unreadable one was skipped (the others still get theirs)."""
    import cv2

    from stereo.preprocess import load_raw_image

    folder.mkdir(parents=True, exist_ok=True)
    failed = []
    for p in pairs:
        path = inp.images.get(p["stem"])
        if path is None:
            continue
        try:
            rgb = load_raw_image(path, inp.bayer, levels=inp.levels)
            if rgb.ndim == 2:
                rgb = np.repeat(rgb[..., None], 3, axis=2)
            h, w = rgb.shape[:2]
            small = cv2.resize(rgb, (THUMBNAIL_PX, max(1, round(h * THUMBNAIL_PX / w))), interpolation=cv2.INTER_AREA)
            # stretched per channel for display: raw underwater frames are dark and blue-green; a thumbnail is for
            # recognising the image, the model and the maps carry the corrected colours
            lo, hi = np.percentile(small.reshape(-1, 3), [1, 99], axis=0)
            small = np.clip((small - lo) / np.maximum(hi - lo, 1e-6), 0, 1)
            ok, data = cv2.imencode(".jpg", (small[..., ::-1] * 255).round().astype(np.uint8),
                                    [cv2.IMWRITE_JPEG_QUALITY, 80])
            if not ok:
                raise ValueError("JPEG encoding failed")
        except Exception as e:  # noqa: BLE001 - one unreadable image costs its thumbnail only
            failed.append(f"{path}: {e}")
            continue
        with atomic_path(folder / f"{p['stem']}.jpg") as tmp:
            tmp.write_bytes(data.tobytes())
        p["thumbnail"] = f"images/{p['stem']}.jpg"
    return failed


def _pairs(pairs_index: Path) -> list[dict]:
    """Each pair's left image name, time and ground footprint (north/east convex hull of its mesh)."""
    try:
        index = json.loads(pairs_index.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise StageError(f"{pairs_index}: line {e.lineno}: not JSON ({e.msg}); expected the pair_meshes index") from e
    out = []
    for k, it in enumerate(index):
        if "stem" not in it or "footprint_ne" not in it:
            raise StageError(f"{pairs_index}: entry {k} has no stem or footprint_ne; expected the pair_meshes index")
        stamp = it.get("stamp_s")
        out.append({"stem": it["stem"], "image": Path(it.get("left_image") or it["stem"]).name,
                    "time_utc": datetime.fromtimestamp(stamp, timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-4]
                    if stamp is not None else "",
                    "camera_ned": np.round(np.asarray(it["world_T_cam"])[:3, 3], 3).tolist()
                    if "world_T_cam" in it else None,
                    "footprint_ne": it["footprint_ne"]})
    return out
