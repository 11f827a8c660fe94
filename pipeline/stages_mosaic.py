"""Camera-only mosaics: the `mosaic` stage of `seafloor process`, and the files of `seafloor mosaic`.

The stage runs on a dive whose navigation is absent (dive.yaml names none, or none is found) or marked unreliable
(mosaic.navigation_unreliable): the left images, in time order, become one mosaic by the mosaic package (SIFT links
between temporal neighbours and overlapping frames of other strips, one robust least-squares alignment, exposure
gains, multi-band blending). On a dive with usable navigation it makes nothing (the orthomosaic is the map then).

Products (pipeline.dive names):
  mosaic_image        the mosaic, RGB(A) PNG (alpha: covered), or, past mosaic.tiled_tiff_px, mosaic_tiff instead
  mosaic_tiff         the mosaic as a tiled, deflated TIFF (large mosaics)
  mosaic_geotiff      the mosaic north-up in a CRS, when navigation (frame positions) or a scale is given (command)
  mosaic_transforms   per frame: placed or why not, the 3x3 transform from frame pixels to mosaic pixels, centre,
                      rotation, scale, gains, links
  mosaic_graph_png    the match graph: frame centres, temporal and cross-strip links
  mosaic_summary      counts, residuals, timings and, with navigation, the frame motion against it (JSON)
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable

import numpy as np

logger = logging.getLogger(__name__)

OUTPUTS = ["mosaic_image", "mosaic_tiff", "mosaic_transforms", "mosaic_graph_png", "mosaic_summary"]
MOSAIC_SETTINGS = ["mosaic"]


@dataclass
class FrameSource:
    """Frames in time order: names, stamps (s; None when unknown), a reader and the camera (K, distortion)."""

    names: list[str]
    stamps_s: np.ndarray | None
    load: Callable[[int], np.ndarray]
    camera: tuple[np.ndarray, np.ndarray] | None = None


def folder_frames(folder: Path, bayer: str | None = None, levels=None, camera=None, stamps_s=None) -> FrameSource:
    """The images of a folder, sorted by name (time order), read by stereo.preprocess.load_raw_image (any bit
    depth, a Bayer mosaic when `bayer` is given, grey or colour). ACFR names give the stamps."""
    from core.errors import DiveLayoutError
    from core.formats.acfr_images import is_acfr_image_name, parse_acfr_image_name
    from core.formats.load import list_image_files
    from stereo.preprocess import load_raw_image

    folder = Path(folder)
    if not folder.is_dir():
        raise DiveLayoutError(f"{folder}: not a folder of images")
    names = list_image_files(folder)
    if any(is_acfr_image_name(n) for n in names):  # a stereo folder: the left images only
        names = [n for n in names if is_acfr_image_name(n) and parse_acfr_image_name(n)[1] == "L"]
        if stamps_s is None:
            stamps_s = np.array([parse_acfr_image_name(n)[0] for n in names])
    if len(names) < 2:
        raise DiveLayoutError(f"{folder}: {len(names)} image files; a mosaic needs at least 2")
    paths = [folder / n for n in names]
    return FrameSource(names, stamps_s, lambda k: load_raw_image(paths[k], bayer, levels=levels), camera)


def dive_frames(dive) -> FrameSource:
    """The dive's left images in time order, at the camera's levels and Bayer pattern, with its left camera."""
    from core.formats.load import load_images

    pairs = load_images(dive.root, dive.spec)
    paths = [dive.image_path(n) for n in pairs.left]
    camera = None
    try:
        cal = dive.calibration
        camera = (cal.K_left, cal.dist_left)
    except Exception as e:  # noqa: BLE001 - the mosaic needs no calibration; say why it goes without
        logger.warning("mosaic: no calibration (%s); images used as they are", e)
    from stereo.preprocess import load_raw_image

    bayer, levels = dive.bayer, dive.image_levels
    return FrameSource([Path(n).name for n in pairs.left], np.asarray(pairs.stamp_s, float),
                       lambda k: load_raw_image(paths[k], bayer, levels=levels), camera)


# --- navigation: frame motion against it, and the georeference ----------------------------------------------------

def similarity_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, dict]:
    """The best similarity (a reflection allowed: image rows run down, north up) from src to dst (Umeyama), as 3x3,
    and its fit: scale, rotation, reflection, RMS and largest residual."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    R = U @ Vt
    s = float(S.sum() / max((a * a).sum() / len(src), 1e-12))
    t = mu_d - s * R @ mu_s
    M = np.eye(3)
    M[:2, :2], M[:2, 2] = s * R, t
    res = np.linalg.norm(dst - (src @ (s * R).T + t), axis=1)
    return M, {"scale": s, "rotation_deg": float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))),
               "reflection": bool(np.linalg.det(R) < 0), "rms": float(np.sqrt(np.mean(res ** 2))),
               "max": float(res.max()), "residuals": res}


def motion_against_navigation(result, stamps_s: np.ndarray, nav_t: np.ndarray, nav_ne: np.ndarray) -> dict:
    """The placed frames' centres against the navigation at their times (linear interpolation): the best
    similarity from mosaic pixels to (east, north) m, its RMS residual, and the step lengths' agreement."""
    placed = sorted(result.transforms)
    t = np.asarray(stamps_s)[placed]
    inside = (t >= nav_t[0]) & (t <= nav_t[-1])
    if inside.sum() < 3:
        return {"frames": int(inside.sum()), "note": "fewer than 3 frames within the navigation's time span"}
    idx = np.asarray(placed)[inside]
    en = np.column_stack([np.interp(t[inside], nav_t, nav_ne[:, 1]), np.interp(t[inside], nav_t, nav_ne[:, 0])])
    c = result.centres()[idx]
    M, fit = similarity_fit(c, en)
    track = float(np.linalg.norm(np.diff(en, axis=0), axis=1).sum())
    step_nav = np.linalg.norm(np.diff(en, axis=0), axis=1)
    step_img = np.linalg.norm(np.diff(c, axis=0), axis=1) * fit["scale"]
    corr = float(np.corrcoef(step_nav, step_img)[0, 1]) if len(step_nav) > 2 and step_nav.std() > 0 else float("nan")
    return {"frames": int(len(idx)), "m_per_px": fit["scale"], "rotation_deg": fit["rotation_deg"],
            "reflection": fit["reflection"], "rms_m": fit["rms"], "max_m": fit["max"], "track_m": track,
            "rms_share_of_track": fit["rms"] / track if track > 0 else float("nan"),
            "step_correlation": corr, "mosaic_to_east_north": M.tolist(), "frames_used": [int(k) for k in idx],
            "east_north": en.tolist()}


# --- writing the products -------------------------------------------------------------------------------------

def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)


def write_image(img: np.ndarray, cov: np.ndarray, png: Path | None, tiff: Path | None) -> Path:
    """The mosaic as an RGBA (or grey + alpha) PNG, or a tiled deflated TIFF when `png` is None."""
    import cv2

    from core.atomic import atomic_path

    u8 = _to_uint8(img)
    alpha = (cov * 255).astype(np.uint8)
    if png is not None:
        if u8.shape[2] == 3:
            data = cv2.cvtColor(np.dstack([u8, alpha]), cv2.COLOR_RGBA2BGRA)
        else:
            data = np.dstack([u8[..., 0], u8[..., 0], u8[..., 0], alpha])
        with atomic_path(png) as tmp:
            ok, buf = cv2.imencode(".png", data)
            Path(tmp).write_bytes(buf.tobytes())
        return png
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    bands = np.concatenate([np.moveaxis(u8, 2, 0), alpha[None]])
    with atomic_path(tiff) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(tmp, "w", driver="GTiff", width=bands.shape[2], height=bands.shape[1],
                           count=bands.shape[0], dtype="uint8", tiled=True, blockxsize=512, blockysize=512,
                           compress="deflate", photometric="RGB" if len(bands) == 4 else "MINISBLACK") as ds:
            ds.write(bands)
    return tiff


def write_geotiff(img: np.ndarray, cov: np.ndarray, path: Path, crs: str, meta: dict) -> None:
    from rasterio.transform import from_origin

    from core.formats.geotiff import write_geotiff as write

    u8 = _to_uint8(img)
    bands = np.concatenate([np.moveaxis(u8, 2, 0), (cov * 255).astype(np.uint8)[None]])
    x0, y0 = meta["origin"]
    write(path, bands, crs, from_origin(x0, y0, meta["pixel_size"], meta["pixel_size"]),
          tags={"source": "seafloor mosaic (camera only)"})


def write_transforms(path: Path, result, source: FrameSource, mosaic_to_out: np.ndarray, to_plane=None) -> None:
    """One row per frame: name, stamp, placed or why not, the 3x3 from frame pixels (distorted image pixels when no
    calibration was given; else undistorted) into the mosaic image's pixels, centre, rotation (of the frame's x axis
    in the image, degrees, clockwise as rows run down), scale, gains, links."""
    from core.atomic import atomic_write_text
    from mosaic.graph import centre_of

    c = centre_of(result.size_wh)
    centred = np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]])
    n_links = np.zeros(result.n_frames, int)
    for lk in result.links:
        n_links[lk.i] += 1
        n_links[lk.j] += 1
    head = ["frame", "image", "stamp_s", "placed", "reason", *[f"h{r}{q}" for r in range(1, 4) for q in range(1, 4)],
            "centre_x_px", "centre_y_px", "rotation_deg", "scale", "links",
            *[f"gain_{ch}" for ch in (("r", "g", "b") if result.channels == 3 else ("grey",))]]
    if to_plane is not None:
        head += ["east_m", "north_m"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for k in range(result.n_frames):
        stamp = "" if source.stamps_s is None else f"{source.stamps_s[k]:.6f}"
        row = [k, source.names[k], stamp]
        if k in result.transforms:
            H = mosaic_to_out @ result.transforms[k] @ centred
            H = H / H[2, 2]
            ctr = H @ np.append(c, 1.0)
            A = H[:2, :2]
            row += [1, "", *[f"{v:.9g}" for v in H.ravel()], f"{ctr[0] / ctr[2]:.3f}", f"{ctr[1] / ctr[2]:.3f}",
                    f"{np.degrees(np.arctan2(A[1, 0], A[0, 0])):.3f}",
                    f"{np.sqrt(abs(np.linalg.det(A))):.6f}"]
        else:
            row += [0, result.skipped.get(k, "not placed"), *[""] * 13]
        row += [int(n_links[k]), *[f"{g:.4f}" for g in result.gains[k]]]
        if to_plane is not None:
            if k in result.transforms:
                p = to_plane @ result.transforms[k] @ np.array([0, 0, 1.0])
                row += [f"{p[0] / p[2]:.3f}", f"{p[1] / p[2]:.3f}"]
            else:
                row += ["", ""]
        w.writerow(row)
    atomic_write_text(path, buf.getvalue())


def write_graph_figure(path: Path, result, title: str = "") -> None:
    """Frame centres in the mosaic, temporal links grey, links between strips red, frames not placed listed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.atomic import atomic_path

    c = result.centres()
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    for kind, colour, lw, label in (("temporal", "0.6", 0.6, "temporal neighbours"),
                                    ("overlap", "tab:red", 0.6, "overlapping, not neighbours in time"),
                                    ("vocabulary", "tab:purple", 0.8, "visual words")):
        seg = [(c[lk.i], c[lk.j]) for lk in result.links if lk.kind == kind and lk.i in result.transforms
               and lk.j in result.transforms]
        if seg:
            from matplotlib.collections import LineCollection

            ax.add_collection(LineCollection(seg, colors=colour, linewidths=lw, label=f"{label} ({len(seg)})"))
    placed = result.placed
    sc = ax.scatter(c[placed, 0], c[placed, 1], c=np.flatnonzero(placed), cmap="viridis", s=10, zorder=3)
    fig.colorbar(sc, ax=ax, label="frame (time order)")
    ax.invert_yaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("mosaic x (px)")
    ax.set_ylabel("mosaic y (px)")
    n_out = int((~placed).sum())
    ax.set_title(title or f"match graph: {int(placed.sum())} of {result.n_frames} frames placed"
                 + (f", {n_out} not" if n_out else ""))
    ax.legend(loc="best", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)


def make_mosaic(source: FrameSource, cfg, paths: dict[str, Path], *, plan=None, nav=None, scale_m_per_px=None,
                crs: str | None = None, workers: int = 2, progress=None) -> dict:
    """Build, render and write one mosaic. paths: product name -> file (mosaic_image, mosaic_tiff,
    mosaic_geotiff, mosaic_transforms, mosaic_graph_png, mosaic_summary). nav: (stamps, north_east) positions;
    with them, or with scale_m_per_px, the mosaic is drawn north-up in `crs` (a PROJ string) and also written
    as a GeoTIFF."""
    from core.atomic import atomic_write_text
    from mosaic.build import build, output_frame, render

    t0 = time.perf_counter()
    n = len(source.names)
    res = build(n, source.load, cfg, camera=source.camera, plan=plan, workers=workers, progress=progress)
    summary = {k: v for k, v in res.info.items()}
    summary.update({"frames": n, "placed": len(res.transforms),
                    "skipped": {source.names[k]: why for k, why in sorted(res.skipped.items())}})
    to_plane = None
    if nav is not None and source.stamps_s is not None:
        motion = motion_against_navigation(res, source.stamps_s, *nav)
        summary["navigation"] = {k: v for k, v in motion.items() if k not in ("frames_used", "east_north")}
        if "mosaic_to_east_north" in motion:
            to_plane = np.asarray(motion["mosaic_to_east_north"])
    elif scale_m_per_px:
        to_plane = np.diag([scale_m_per_px, -scale_m_per_px, 1.0])  # rows down, north up
    M, shape, meta = output_frame(res, to_plane=to_plane, max_px=cfg.max_mosaic_px)
    t1 = time.perf_counter()
    img, cov, rinfo = render(res, source.load, M, shape, cfg, camera=source.camera, progress=progress)
    summary["time_s"]["render"] = rinfo["time_s"]
    big = max(shape) > cfg.tiled_tiff_px
    made = write_image(img, cov, None if big else paths["mosaic_image"], paths["mosaic_tiff"] if big else None)
    summary["image"] = {"path": made.name, "width_px": shape[1], "height_px": shape[0],
                        "covered_share": float(cov.mean()), **meta}
    not_made = {("mosaic_image" if big else "mosaic_tiff"):
                f"the mosaic's longer side is {max(shape)} px, {'above' if big else 'within'} "
                f"mosaic.tiled_tiff_px = {cfg.tiled_tiff_px}"}
    if to_plane is not None and crs and "mosaic_geotiff" in paths:
        write_geotiff(img, cov, paths["mosaic_geotiff"], crs, meta)
        summary["geotiff"] = {"crs": crs, "pixel_size_m": meta["pixel_size"], "origin_east_north": meta["origin"]}
    write_transforms(paths["mosaic_transforms"], res, source, M, to_plane)
    write_graph_figure(paths["mosaic_graph_png"], res)
    summary["time_s"]["total"] = time.perf_counter() - t0
    summary["time_s"]["per_frame"] = summary["time_s"]["total"] / n
    summary["summary"] = (f"{len(res.transforms)} of {n} frames placed, {len(res.links)} links "
                          f"({summary['links_by_kind']['overlap']} between strips), "
                          f"residual median {summary['residual_px_median']:.2f} px, "
                          f"{shape[1]}x{shape[0]} px in {summary['time_s']['total']:.1f} s")
    atomic_write_text(paths["mosaic_summary"], json.dumps(summary, indent=1, default=_json_default) + "\n")
    summary["not_made"] = not_made
    summary["_result"] = res
    return summary


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --- the stage ----------------------------------------------------------------------------------------------------

def navigation_state(dive) -> str:
    """"absent" when the dive has no navigation to read, else "present"."""
    from core.errors import SeafloorError

    try:
        nav = dive.nav
    except SeafloorError as e:
        logger.info("mosaic: no navigation (%s)", e)
        return "absent"
    # DVL velocities or USBL fixes: something that places the vehicle (depth and attitude alone do not)
    has = any(getattr(nav, f, None) is not None and len(getattr(nav, f).stamp_s) > 0 for f in ("dvl", "usbl"))
    return "present" if has else "absent"


def mosaic_stage(ctx) -> dict:
    """The camera-only mosaic of the dive's left images, when its navigation is absent or marked unreliable."""
    dive, cfg = ctx.dive, ctx.cfg.mosaic
    state = "unreliable" if cfg.navigation_unreliable else navigation_state(dive)
    if state == "present":
        why = "the dive has navigation (set mosaic.navigation_unreliable=true to mosaic from the images alone)"
        return {"enabled": False, "not_made": {o: why for o in OUTPUTS}, "summary": f"not run ({why})"}
    source = dive_frames(dive)
    paths = {name: dive.path(name) for name in OUTPUTS}
    # threads of this process (features and matching release the GIL); the results do not depend on their number
    out = make_mosaic(source, cfg, paths, workers=max(1, min(4, os.cpu_count() or 1)))
    out.pop("_result", None)
    out["navigation_state"] = state
    # the report shows these (the mosaic itself when it is a PNG small enough for a page)
    out["figures"] = [str(paths[n].relative_to(dive.products)) for n in ("mosaic_image", "mosaic_graph_png")
                      if n not in out["not_made"] and paths[n].exists()]
    return out


STAGES = [
    ("mosaic", mosaic_stage, ["raw:*"], OUTPUTS, MOSAIC_SETTINGS),
]
